"""rt.recording: round trip, torn tails, corruption, fsync cadence, safe names."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rt import recording as rec
from rt.messages import Click, Keyframe, VideoFrame
from rt.recording import (
    MAGIC,
    ReadReport,
    RecordingError,
    RecordingWriter,
    read_recording,
    read_segment,
    read_session,
    recording_dir,
)
from tests.rt.doubles import box_frame


def video(i: int, depth: bool = False) -> VideoFrame:
    rng = np.random.default_rng(i)
    img = np.zeros((48, 64, 3), np.uint8)
    img[:, :32] = (40, 120, 200)
    img[10:30, 40:60] = rng.integers(0, 255, 3)
    d = np.full((48, 64), 1234, np.uint16) if depth else None
    return VideoFrame(frame_id=i, capture_ns=1000 + i, stamps=(("capture", 2000 + i),),
                      width=64, height=48, pixel_format="bgr8", pixels=img, depth=d)


def write_some(root, name="take1", n=5):
    w = RecordingWriter(root, name, session={"part_names": ["a"]})
    msgs = []
    for i in range(n):
        for stream, m in (("video", video(i, depth=i % 2 == 0)), ("boxes", box_frame(i)),
                          ("control", Keyframe(control_id=i + 1, label=f"k{i}"))):
            w.write(stream, m)
            msgs.append((stream, m))
    w.close()
    return w, msgs


def test_round_trip(tmp_path) -> None:
    w, msgs = write_some(tmp_path)
    got = list(read_recording(w.dir))
    assert [(r.stream, type(r.message)) for r in got] == [(s, type(m)) for s, m in msgs]
    for r, (_, m) in zip(got, msgs, strict=True):
        if isinstance(m, VideoFrame):
            assert r.message.frame_id == m.frame_id and r.message.stamps == m.stamps
            assert np.abs(r.message.pixels.astype(int) - m.pixels).mean() < 3  # JPEG q90
            if m.depth is not None:
                np.testing.assert_array_equal(r.message.depth, m.depth)  # PNG: lossless
        else:
            assert r.message == m
    assert read_session(w.dir) == {"part_names": ["a"]}


def test_a_restarted_writer_appends_a_new_segment(tmp_path) -> None:
    write_some(tmp_path, n=2)
    w2, _ = write_some(tmp_path, n=3)
    segs = sorted(w2.dir.glob("segment-*.dbrec"))
    assert [p.name for p in segs] == ["segment-000001.dbrec", "segment-000002.dbrec"]
    assert len(list(read_recording(w2.dir))) == 15


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 1.0))
def test_a_torn_tail_yields_exactly_the_complete_records(tmp_path, cut: float) -> None:
    name = f"t{int(cut * 1e9)}"
    w, msgs = write_some(tmp_path, name=name, n=3)
    data = w.path.read_bytes()
    # record boundaries, from the file itself
    bounds, off = [len(MAGIC)], len(MAGIC)
    while off < len(data):
        size = int.from_bytes(data[off:off + 4], "little")
        off += 8 + size
        bounds.append(off)
    n = int(cut * len(data))
    w.path.write_bytes(data[:n])
    report = ReadReport()
    if n < len(MAGIC):
        with pytest.raises(RecordingError, match="magic"):
            list(read_segment(w.path, report))
        return
    got = list(read_segment(w.path, report))
    complete = sum(1 for b in bounds[1:] if b <= n)
    assert len(got) == complete
    assert (report.torn is None) == (n in bounds)


def test_crc_mismatch_stops_cleanly(tmp_path) -> None:
    w, msgs = write_some(tmp_path, n=2)
    data = bytearray(w.path.read_bytes())
    data[-3] ^= 0xFF  # corrupt the last record's payload
    w.path.write_bytes(bytes(data))
    report = ReadReport()
    got = list(read_segment(w.path, report))
    assert len(got) == len(msgs) - 1
    assert "CRC" in report.torn[0]


def test_oversize_length_is_treated_as_a_torn_tail(tmp_path) -> None:
    w, _ = write_some(tmp_path, n=1)
    with open(w.path, "ab") as f:
        f.write((rec.MAX_RECORD_BYTES + 1).to_bytes(4, "little") + b"\0\0\0\0")
    report = ReadReport()
    assert len(list(read_segment(w.path, report))) == 3
    assert "over the limit" in report.torn[0]


def test_fsync_at_least_every_second(tmp_path, monkeypatch) -> None:
    calls: list[float] = []
    real = os.fsync
    monkeypatch.setattr(rec.os, "fsync", lambda fd: (calls.append(time.monotonic()), real(fd)))
    monkeypatch.setattr(rec, "FSYNC_S", 0.2)
    w = RecordingWriter(tmp_path, "sync")
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        w.write("boxes", box_frame(1))
        time.sleep(0.02)
    assert len(calls) >= 4  # every 0.2 s over 1 s
    assert max(np.diff(calls)) < 0.2 + 0.1
    w.close()
    assert len(calls) >= 5  # and at close


@pytest.mark.parametrize("name", ["../escape", "/abs", ".hidden", "a/b", "..", ".", "",
                                  "x" * 129, "sp ace", "nul\0"])
def test_names_cannot_escape(tmp_path, name: str) -> None:
    with pytest.raises(RecordingError):
        recording_dir(tmp_path, name)


def test_a_symlink_out_of_the_root_is_refused(tmp_path) -> None:
    outside = tmp_path / "outside"
    outside.mkdir()
    root = tmp_path / "root"
    root.mkdir()
    (root / "link").symlink_to(outside)
    with pytest.raises(RecordingError, match="outside"):
        recording_dir(root, "link")
    assert recording_dir(root, "ok-name_1.v2") == (root / "ok-name_1.v2").resolve()


def test_bad_record_content_is_skipped_not_fatal(tmp_path) -> None:
    import zlib

    import msgpack

    w = RecordingWriter(tmp_path, "bad")
    w.write("control", Click(control_id=1, x=1, y=2, part=0, frame_id=0))
    payload = msgpack.packb(["boxes", "msg", 1, b"not a message"])
    w._file.write(rec.HEADER.pack(len(payload), zlib.crc32(payload)) + payload)
    w.write("boxes", box_frame(3))
    w.close()
    report = ReadReport()
    got = list(read_recording(w.dir, report))
    assert [r.stream for r in got] == ["control", "boxes"]
    assert report.skipped == 1 and report.torn is None


def test_no_segments_is_an_error(tmp_path) -> None:
    with pytest.raises(RecordingError, match="no segment"):
        list(read_recording(tmp_path))
