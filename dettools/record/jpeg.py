"""What an import needs to know of a JPEG without decoding it: that it is whole, its size, and
the quality its quantisation table was made at, so `det import` can copy a source's own JPEG
frames (an MJPG video's packets, a folder of .jpg files) into the log as they are (issue 20:
decoding and re-encoding every frame cost more than the whole import should, and lost
quality twice).
"""

from __future__ import annotations

import numpy as np

# The IJG standard luminance quantisation table (the JPEG standard's Annex K.1) in natural
# order, and the zigzag order a DQT segment stores a table in (ZIGZAG[k]: the natural index
# of the k-th value).
STD_LUMA = np.array([
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56,
    14, 17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92,
    49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99])
ZIGZAG = np.array([
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20, 13, 6, 7, 14, 21, 28,
    35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59, 52, 45, 38, 31, 39, 46, 53, 60, 61, 54, 47, 55, 62, 63])
SOF = {0xC0, 0xC1, 0xC2}  # baseline, extended and progressive Huffman frames: what OpenCV's libjpeg reads


def ijg_table(quality: int) -> np.ndarray:
    """(64,) the luminance table libjpeg (and OpenCV's imencode) writes at `quality`, natural order."""
    scale = 5000 // quality if quality < 50 else 200 - 2 * quality
    return np.clip((STD_LUMA * scale + 50) // 100, 1, 255)


TABLES = np.stack([ijg_table(q) for q in range(1, 101)])  # (100, 64): quality q's in row q - 1
_QUALITY: dict[bytes, int] = {}  # a DQT's table (zigzag bytes) -> its quality: a stream repeats one table


def quality(zigzag: bytes) -> int:
    """The IJG quality whose luminance table is nearest a DQT's (64 bytes, zigzag order)."""
    if zigzag not in _QUALITY:
        natural = np.empty(64, int)
        natural[ZIGZAG] = np.frombuffer(zigzag, np.uint8)
        _QUALITY[zigzag] = int(np.abs(TABLES - natural).mean(axis=1).argmin()) + 1
    return _QUALITY[zigzag]


def whole(data: bytes) -> bytes | None:
    """`data` up to its end-of-image marker (a container may pad a packet with a few bytes
    after it), or None where it does not start and end as a JPEG does."""
    end = data.rfind(b"\xff\xd9", max(0, len(data) - 16))
    return data[: end + 2] if data[:2] == b"\xff\xd8" and end > 0 else None


def info(data: bytes) -> tuple[int, int, int | None] | None:
    """(width, height, quality) of a whole JPEG (SOI first, EOI last, a baseline or progressive
    Huffman frame header with 1 or 3 components and a Huffman table), or None where it is not
    one a copy can be trusted for (a motion JPEG without its own Huffman tables, arithmetic
    coding, CMYK, a truncated stream). quality: the IJG quality whose luminance table is
    nearest the first one (exact for libjpeg's own files; for another encoder's tables, such
    as FFmpeg's, the libjpeg quality nearest them), None without one."""
    if len(data) < 4 or data[:2] != b"\xff\xd8" or data[-2:] != b"\xff\xd9":
        return None
    i, size, luma, huffman = 2, None, None, False
    while i + 4 <= len(data) and data[i] == 0xFF:
        marker, length = data[i + 1], int.from_bytes(data[i + 2 : i + 4], "big")
        seg = data[i + 4 : i + 2 + length]
        if marker == 0xDB and luma is None and seg and seg[0] >> 4 == 0 and len(seg) >= 65:
            luma = bytes(seg[1:65])
        elif marker == 0xC4:
            huffman = True
        elif marker in SOF and len(seg) >= 6:
            size = (int.from_bytes(seg[3:5], "big"), int.from_bytes(seg[1:3], "big"), seg[5])
        elif 0xC3 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return None  # lossless or arithmetic-coded: not for libjpeg's default build
        if marker == 0xDA:  # start of scan: the headers are over
            break
        i += 2 + length
    if size is None or not huffman or size[2] not in (1, 3) or 0 in size[:2]:
        return None
    return size[0], size[1], None if luma is None else quality(luma)
