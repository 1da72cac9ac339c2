"""rt.recording: round trip, torn tails, corruption, fsync cadence, safe names."""

from __future__ import annotations

import os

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
    now = [0.0]  # a fake clock: the test cannot be late however loaded the machine is
    calls: list[float] = []
    real = os.fsync
    monkeypatch.setattr(rec.os, "fsync", lambda fd: (calls.append(now[0]), real(fd)))
    w = RecordingWriter(tmp_path, "sync", clock=lambda: now[0])
    for _ in range(250):  # a box every 20 ms for 5 s
        w.write("boxes", box_frame(1))
        now[0] += 0.02
        w.tick()
    assert len(calls) >= 4 and calls[0] <= rec.FSYNC_S + 0.021
    assert max(np.diff(calls)) <= rec.FSYNC_S + 0.021
    n = len(calls)
    w.close()
    assert len(calls) == n + 1  # and at close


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
    record = rec.HEADER.pack(len(payload), zlib.crc32(payload)) + payload
    w._write_whole(record)
    w._segment_bytes += len(record)
    w.write("boxes", box_frame(3))
    w.close()
    report = ReadReport()
    got = list(read_recording(w.dir, report))
    assert [r.stream for r in got] == ["control", "boxes"]
    assert report.skipped == 1 and report.torn is None


def test_no_segments_is_an_error(tmp_path) -> None:
    with pytest.raises(RecordingError, match="no segment"):
        list(read_recording(tmp_path))


# ------------------------------------------------------------------ a disk that refuses writes


def test_a_folder_that_cannot_be_created_is_a_clear_error(tmp_path) -> None:
    blocker = tmp_path / "recordings"
    blocker.write_text("a file where the folder should be")
    with pytest.raises(RecordingError, match=r"cannot record into .*recordings/take1"):
        RecordingWriter(blocker, "take1")


def test_a_read_only_folder_is_a_clear_error(tmp_path, monkeypatch) -> None:
    import errno

    real_open = os.open

    def read_only(path, flags, *a):  # noqa: ANN001, ANN202 - os.open's signature
        if flags & os.O_CREAT:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, flags, *a)

    monkeypatch.setattr(rec.os, "open", read_only)  # root ignores chmod, so the fs says no
    with pytest.raises(RecordingError, match="Read-only file system.*--record-root"):
        RecordingWriter(tmp_path, "take1")


_REAL_WRITE = os.write


class FullDisk:
    """os.write that accepts ``room`` more bytes, then fails with ENOSPC (a short write first,
    the way a real full disk tears a record)."""

    def __init__(self, room: int) -> None:
        self.room = room
        self.real = _REAL_WRITE

    def __call__(self, fd: int, data) -> int:  # noqa: ANN001 - bytes-like
        import errno

        if self.room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = self.real(fd, bytes(data[: self.room]))
        self.room -= n
        return n


def test_a_full_disk_holds_records_keeps_the_file_whole_and_loses_nothing(tmp_path,
                                                                          monkeypatch) -> None:
    w = RecordingWriter(tmp_path, "take")
    for i in range(3):
        w.write("boxes", box_frame(i))
    disk = FullDisk(room=100)  # the next record tears after 100 bytes
    monkeypatch.setattr(rec.os, "write", disk)
    for i in range(3, 8):
        w.write("boxes", box_frame(i))
    assert "No space left on device" in w.error and w.pending == 5 and w.records == 3
    # meanwhile the file on disk ends on a whole record: a reader sees the first 3, cleanly
    report = ReadReport()
    assert [r.message.frame_id for r in read_segment(w.path, report)] == [0, 1, 2]
    assert not report.torn
    disk.room = 1 << 30  # space again: the next retry writes everything, in order
    w._last_try -= rec.RETRY_S
    w.tick()
    assert w.error == "" and w.pending == 0 and w.records == 8 and w.dropped == 0
    w.write("boxes", box_frame(8))
    w.close()
    assert [r.message.frame_id for r in read_recording(w.dir)] == list(range(9))


def test_while_the_disk_refuses_memory_is_capped_oldest_video_first(tmp_path,
                                                                    monkeypatch) -> None:
    w = RecordingWriter(tmp_path, "take")
    monkeypatch.setattr(rec.os, "write", FullDisk(room=0))
    for i in range(4):
        w.write("video", video(i))
        w.write("boxes", box_frame(i))
    sizes = [len(r) for _, r in w._pending]  # video 0, box 0, video 1, ...
    # room for everything but video 0 (plus slack for box 4 being a few bytes longer)
    monkeypatch.setattr(rec, "MAX_PENDING_BYTES", w._pending_bytes + sizes[1] - sizes[0] + 16)
    w.write("boxes", box_frame(4))
    assert w.dropped == 1 and [k for k, _ in w._pending].count("jpeg") == 3
    monkeypatch.setattr(rec.os, "write", FullDisk(room=1 << 30))
    w.close()
    got = [(r.stream, r.message.frame_id) for r in read_recording(w.dir)]
    assert ("video", 0) not in got and ("video", 1) in got
    assert [f for s, f in got if s == "boxes"] == [0, 1, 2, 3, 4]  # every box kept


def test_a_killed_recorder_loses_nothing_it_was_given(tmp_path) -> None:
    import signal
    import subprocess
    import sys

    code = (
        "import sys, time\n"
        "from rt.recording import RecordingWriter\n"
        "from tests.rt.doubles import box_frame\n"
        "w = RecordingWriter(sys.argv[1], 'take')\n"
        "for i in range(200):\n"
        "    w.write('boxes', box_frame(i))\n"
        "print(200, flush=True)\n"
        "time.sleep(60)\n")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], cwd=root,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "200"
        proc.send_signal(signal.SIGKILL)  # no close, no fsync: only what the kernel holds
        proc.wait(10)
    finally:
        proc.kill()
    frames = [r.message.frame_id for r in read_recording(tmp_path / "take")]
    assert frames == list(range(200))
