"""det import: a video or an image folder plus an IMU CSV on an offset clock."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dettools import topics
from dettools.errors import InputError
from dettools.log import LogReader
from dettools.record.importer import ImportConfig, import_recording, read_imu_csv
from dettools.record.sim import SESSION_EPOCH_NS


def make_video(path, n=20, fps=15.0, size=(64, 48)):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    for i in range(n):
        img = np.full((size[1], size[0], 3), (i * 10) % 256, np.uint8)
        cv2.putText(img, str(i), (5, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
        vw.write(img)
    vw.release()
    return path


def write_csv(path, rows, header="timestamp_s,angle_deg"):
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def test_video_and_offset_imu(tmp_path):
    video = make_video(tmp_path / "clip.avi")
    csv = write_csv(tmp_path / "imu.csv", [f"{10 + i * 0.05:.3f},{i * 0.5}" for i in range(30)])
    out = tmp_path / "out.mcap"
    # the IMU clock reads 10 s at the video's first frame
    r = import_recording(ImportConfig(video, csv, imu_offset_s=-10.0), out)
    assert r["frames"] == 20 and r["fps"] == pytest.approx(15.0)
    with LogReader(out) as log:
        ft = log.frame_times()
        assert len(ft) == 20 and ft[0] == SESSION_EPOCH_NS
        np.testing.assert_allclose(np.diff(ft), 1e9 / 15, atol=1)
        t, a = log.angles(topics.IMU_ANGLE)
        assert t[0] == SESSION_EPOCH_NS and t[1] - t[0] == 50_000_000
        np.testing.assert_allclose(a, np.arange(30) * 0.5)
        imgs = [img for _, _, img in log.frames()]
        assert abs(int(imgs[5][40, 60, 0]) - 50) < 8  # frame 5 is grey level 50: order kept
        assert log.session()["source"] == "import"
        assert [p["tool"] for p in log.passes()] == ["det import"]


def test_image_folder_in_natural_order(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    for i in (1, 2, 10):
        cv2.imwrite(str(d / f"f{i}.png"), np.full((32, 32, 3), i * 20, np.uint8))
    out = tmp_path / "o.mcap"
    import_recording(ImportConfig(d, fps=10), out)
    with LogReader(out) as log:
        vals = [int(img[0, 0, 0]) for _, _, img in log.frames()]
    assert len(vals) == 3 and all(abs(v - e) < 5 for v, e in zip(vals, (20, 40, 200))), vals  # f1, f2, f10: not f1, f10, f2
    with pytest.raises(InputError, match="give --fps"):
        import_recording(ImportConfig(d), tmp_path / "p.mcap")


@pytest.mark.parametrize(
    "rows,header,match",
    [
        (["0.0,1.0", "0.1,nan"], "timestamp_s,angle_deg", r"imu.csv: line 3: angle_deg is not a finite number \(nan\)"),
        (["0.0,1.0", "0.2,1.0", "0.1,2.0"], "timestamp_s,angle_deg", r"imu.csv: line 4: timestamp_s goes backwards"),
        (["0.0,1.0", "0.0,1.0"], "timestamp_s,angle_deg", r"line 3: timestamp_s goes backwards or repeats"),
        (["0.0,1.0"], "time,angle", r"imu.csv: header must start with timestamp_s,angle_deg"),
        (["0.0,abc"], "timestamp_s,angle_deg", r"imu.csv: line 2: not numbers"),
        ([], "timestamp_s,angle_deg", r"imu.csv: no IMU samples"),
    ],
)
def test_bad_csv_is_named_with_its_line_and_nothing_is_written(tmp_path, rows, header, match):
    csv = write_csv(tmp_path / "imu.csv", rows, header)
    video = make_video(tmp_path / "clip.avi", n=3)
    with pytest.raises(InputError, match=match):
        import_recording(ImportConfig(video, csv), tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.avi", "imu.csv"]


def test_unreadable_video(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 1000)
    with pytest.raises(InputError, match=r"bad.mp4: cannot be read as a video"):
        import_recording(ImportConfig(bad), tmp_path / "out.mcap")
    with pytest.raises(InputError, match="no such file"):
        import_recording(ImportConfig(tmp_path / "none.mp4"), tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_read_imu_csv_accepts_extra_columns_and_blank_lines(tmp_path):
    p = tmp_path / "i.csv"
    p.write_text("timestamp_s,angle_deg,temp\n0.0,1.5,20\n\n0.01,1.6,20\n")
    t, a = read_imu_csv(p)
    assert list(t) == [0.0, 0.01] and list(a) == [1.5, 1.6]


def _jpegs(log) -> list[bytes]:
    from dettools.log import messages

    return [messages.image_jpeg(m.data) for _, _, m in log.messages([topics.CAMERA_IMAGE], log_time_order=True)]


def test_mjpg_frames_are_copied_as_the_video_holds_them(tmp_path):
    video = make_video(tmp_path / "clip.avi", n=12, size=(96, 64))
    cap = cv2.VideoCapture(str(video))
    cap.set(cv2.CAP_PROP_FORMAT, -1)
    packets = []
    while True:
        ok, p = cap.read()
        if not ok:
            break
        packets.append(p.tobytes())
    ref = cv2.VideoCapture(str(video))
    r = import_recording(ImportConfig(video), tmp_path / "c.mcap")
    assert r["copied"] == 12 and r["reencoded_because"] == ""
    with LogReader(tmp_path / "c.mcap") as log:
        got = _jpegs(log)
        assert [g == p[: len(g)] for g, p in zip(got, packets)] == [True] * 12  # the packets' bytes (up to any padding after EOI)
        for _, _, img in log.frames():  # and they decode to the frames OpenCV shows
            assert np.abs(img.astype(int) - ref.read()[1]).mean() < 3
        s = log.session()
        assert s["frames_copied"] == "12" and (s["width"], s["height"]) == ("96", "64") and 1 <= int(s["jpeg_quality"]) <= 100
    r = import_recording(ImportConfig(video, reencode=True, jpeg_quality=60), tmp_path / "e.mcap")
    assert r["copied"] == 0 and r["reencoded_because"] == "--reencode"
    with LogReader(tmp_path / "e.mcap") as log:
        assert log.jpeg_quality() == 60 and _jpegs(log)[0] != packets[0]


def test_a_folder_of_jpegs_is_copied_and_other_images_are_encoded(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    files = []
    for i in range(3):
        img = np.full((40, 48, 3), 30 + 50 * i, np.uint8)
        cv2.circle(img, (20, 20), 8, (255, 0, 0), -1)
        ok, data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 75])
        (d / f"f{i}.jpg").write_bytes(data.tobytes())
        files.append(data.tobytes())
    r = import_recording(ImportConfig(d, fps=10), tmp_path / "a.mcap")
    assert r["copied"] == 3 and r["reencoded_because"] == ""
    with LogReader(tmp_path / "a.mcap") as log:
        assert _jpegs(log) == files and log.jpeg_quality() == 75  # the files' own quality, read from their table
    cv2.imwrite(str(d / "f3.png"), np.zeros((40, 48, 3), np.uint8))
    r = import_recording(ImportConfig(d, fps=10), tmp_path / "b.mcap")
    assert r["copied"] == 3 and r["reencoded_because"].startswith("1 of 4 images are not JPEG files")
    (d / "f3.png").unlink()
    (d / "f1.jpg").write_bytes(files[1][: len(files[1]) // 2])  # truncated: no end-of-image marker
    with pytest.raises(InputError, match=r"f1.jpg: cannot be read as an image"):
        import_recording(ImportConfig(d, fps=10), tmp_path / "t.mcap")
    assert not (tmp_path / "t.mcap").exists()


def test_jpeg_info_reads_size_and_quality_without_decoding():
    from dettools.record import jpeg

    img = (np.random.default_rng(0).random((30, 50, 3)) * 255).astype(np.uint8)
    for q in (10, 37, 70, 95):
        data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])[1].tobytes()
        assert jpeg.info(data) == (50, 30, q)
        assert jpeg.whole(data + b"\x00\x00") == data and jpeg.info(data[:-1]) is None
    no_tables = bytearray(data)  # a motion JPEG without its Huffman tables (DHT, 0xFFC4) is not trusted
    while (i := bytes(no_tables).find(b"\xff\xc4")) >= 0:
        del no_tables[i : i + 2 + int.from_bytes(no_tables[i + 2 : i + 4], "big")]
    assert jpeg.info(bytes(no_tables)) is None


def _exif(orientation: int) -> bytes:
    """An APP1 EXIF segment holding one tag, Orientation (0x0112)."""
    tiff = b"II*\x00" + (8).to_bytes(4, "little") + (1).to_bytes(2, "little")
    tiff += (0x0112).to_bytes(2, "little") + (3).to_bytes(2, "little") + (1).to_bytes(4, "little") + orientation.to_bytes(2, "little") + b"\x00\x00"
    body = b"Exif\x00\x00" + tiff + (0).to_bytes(4, "little")
    return b"\xff\xe1" + (len(body) + 2).to_bytes(2, "big") + body


def test_jpeg_info_refuses_what_a_copy_would_change():
    from dettools.record import jpeg

    data = cv2.imencode(".jpg", np.full((30, 50, 3), 128, np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()
    upright, turned = (data[:2] + _exif(k) + data[2:] for k in (1, 6))
    assert jpeg.info(upright) == (50, 30, 80)
    assert jpeg.info(turned) is None  # a decoder turns it: 30 wide, not the header's 50
    assert cv2.imdecode(np.frombuffer(turned, np.uint8), cv2.IMREAD_COLOR).shape[:2] == (50, 30)
    filled = data[:2] + b"\xff\xff" + data[2:]  # fill bytes before the first marker
    assert jpeg.info(filled) == (50, 30, 80)


def test_an_image_that_cannot_be_opened_is_named(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    cv2.imwrite(str(d / "f0.jpg"), np.zeros((16, 16, 3), np.uint8))
    (d / "f1.jpg").mkdir()  # a folder named like an image: reading it fails as a locked file would
    with pytest.raises(InputError, match=r"f1.jpg: cannot be opened"):
        import_recording(ImportConfig(d, fps=10), tmp_path / "o.mcap")
    assert not (tmp_path / "o.mcap").exists()


def test_the_import_does_not_load_the_simulation():
    """`det import` needs no SciPy (the simulation's operator imports scipy.signal and
    scipy.interpolate: a second of the command's start-up)."""
    import subprocess
    import sys

    code = "import sys, dettools.record.importer; print(sorted(m for m in sys.modules if m.startswith(('scipy', 'dettools.record.sim'))))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out
