"""What an import needs to know of a JPEG without decoding it: that it is whole, its size, and
the quality its quantisation table was made at, so `det import` can copy a source's own JPEG
frames (an MJPG video's packets, a folder of .jpg files) into the log as they are: decoding
and re-encoding every frame would cost more than the whole import should, and lose quality twice.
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
    """(width, height, quality) of a JPEG a copy can keep: whole (SOI first, EOI last), an 8-bit
    baseline or progressive Huffman frame with 1 or 3 components and its own Huffman tables, no
    EXIF rotation (a decoder would turn the picture, so its size would not be the header's).
    None for any other (a motion JPEG without its tables, arithmetic or 12-bit coding, CMYK, a
    truncated stream). quality: the IJG quality of the first component's table (quality())."""
    if len(data) < 4 or data[:2] != b"\xff\xd8" or data[-2:] != b"\xff\xd9":
        return None
    tables, frame, huffman = {}, None, False
    for marker, seg in _segments(data):
        if marker is None:
            return None
        if marker == 0xDB:
            tables.update(_tables(seg))
        elif marker == 0xC4:
            huffman = True
        elif marker in SOF and len(seg) >= 6 + 3 * seg[5]:
            frame = seg
        elif 0xC3 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return None  # lossless or arithmetic-coded: not for libjpeg's default build
        elif marker == 0xE1 and _rotated(seg):
            return None
    if frame is None or not huffman or frame[0] != 8 or frame[5] not in (1, 3):
        return None
    width, height = int.from_bytes(frame[3:5], "big"), int.from_bytes(frame[1:3], "big")
    if 0 in (width, height):
        return None
    luma = tables.get(frame[8])  # the first component's table id (Tq)
    return width, height, None if luma is None else quality(luma)


def _segments(data: bytes):
    """(marker, its segment's bytes) of the headers after SOI, up to and with the start of
    scan; (None, b"") where the stream is not made of markers there."""
    i = 2
    while i + 2 <= len(data):
        if data[i] != 0xFF:
            yield None, b""
            return
        while i + 1 < len(data) and data[i + 1] == 0xFF:  # fill bytes before a marker
            i += 1
        marker = data[i + 1]
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # TEM, RSTn, SOI: no length
            i += 2
            continue
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        yield marker, data[i + 4 : i + 2 + length]
        if marker == 0xDA:  # start of scan: the headers are over
            return
        i += 2 + length


def _tables(seg: bytes) -> dict[int, bytes]:
    """{table id: its 64 entries as bytes, zigzag order} of a DQT segment (several tables, 8- or
    16-bit; a 16-bit entry is kept as its low byte, clipped at 255, as libjpeg's tables are)."""
    out, j = {}, 0
    while j < len(seg):
        pq, tq = seg[j] >> 4, seg[j] & 15
        n = 64 * (2 if pq else 1)
        vals = seg[j + 1 : j + 1 + n]
        if len(vals) < n:
            break
        out[tq] = vals if not pq else bytes(min(255, int.from_bytes(vals[2 * k : 2 * k + 2], "big")) for k in range(64))
        j += 1 + n
    return out


def _rotated(app1: bytes) -> bool:
    """Whether an APP1 segment is EXIF with an Orientation (tag 0x0112) other than 1."""
    if not app1.startswith(b"Exif\x00\x00") or len(app1) < 14:
        return False
    t = app1[6:]
    order = "little" if t[:2] == b"II" else "big"
    at = int.from_bytes(t[4:8], order)
    if at + 2 > len(t):
        return False
    for k in range(int.from_bytes(t[at : at + 2], order)):
        e = t[at + 2 + 12 * k : at + 14 + 12 * k]
        if len(e) == 12 and int.from_bytes(e[:2], order) == 0x0112:
            return int.from_bytes(e[8:10], order) not in (0, 1)
    return False
