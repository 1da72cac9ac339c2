"""The record stage when the disk says no: an unwritable folder is refused with a clear
message and the stage keeps running; a full disk is said once, held, and written when space
returns."""

from __future__ import annotations

import pytest

from rt import recording as rec
from rt.messages import RecordStart, RecordStop
from rt.recording import read_recording
from rt.stages.record_stage import RecordWorker
from rt.worker import WorkerContext
from tests.rt.doubles import box_frame
from tests.rt.test_recording import FullDisk


class Logged(WorkerContext):
    def __init__(self, params: dict) -> None:
        super().__init__("record", params, offline=False)
        self.lines: list[str] = []

    def log(self, text: str) -> None:
        self.lines.append(text)


def opened(**params) -> tuple[RecordWorker, Logged]:  # noqa: ANN003 - stage params
    w = RecordWorker(**params)
    ctx = Logged(dict(w.params))
    w.open(ctx)
    return w, ctx


def test_an_unwritable_root_is_refused_clearly_and_the_stage_keeps_running(tmp_path) -> None:
    (tmp_path / "ro").write_text("not a folder")
    w, ctx = opened(root=str(tmp_path / "ro"), name="take")  # open() does not raise
    assert w.writer is None and w.counters()["refused"] == 1
    assert any("recording refused: cannot record into" in s and "--record-root" in s
               for s in ctx.lines), ctx.lines
    assert list(w.process("boxes", box_frame(0))) == []  # still processes
    w.on_control(RecordStart(control_id=1, name="take"))  # a second try, same answer
    assert w.counters()["refused"] == 2
    w.params["root"] = str(tmp_path / "ok")  # the user picks another folder
    w.on_control(RecordStart(control_id=2, name="take2"))
    w.process("boxes", box_frame(1))
    w.on_control(RecordStop(control_id=3))
    assert [r.message.frame_id for r in read_recording(tmp_path / "ok" / "take2")] == [1]


def test_a_full_disk_is_said_once_held_and_written_later(tmp_path, monkeypatch) -> None:
    w, ctx = opened(root=str(tmp_path), name="take")
    w.process("boxes", box_frame(0))
    disk = FullDisk(room=0)
    monkeypatch.setattr(rec.os, "write", disk)
    for i in range(1, 6):
        w.process("boxes", box_frame(i))
        w.tick()
    said = [s for s in ctx.lines if "No space left on device" in s]
    assert len(said) == 1 and "retrying every second" in said[0]
    c = w.counters()
    assert c["disk_refusing"] == 1 and c["held_in_memory"] == 5 and c["write_errors"] == 0
    disk.room = 1 << 30
    w.writer._last_try -= rec.RETRY_S
    w.tick()
    assert any("takes writes again" in s for s in ctx.lines)
    assert w.counters()["disk_refusing"] == 0 and w.counters()["held_in_memory"] == 0
    w.close()
    assert [r.message.frame_id for r in read_recording(tmp_path / "take")] == list(range(6))


@pytest.mark.parametrize("name", ["../up", "/abs", "a/b", ".hidden", "x" * 200, ""])
def test_record_start_names_cannot_escape_the_root(tmp_path, name: str) -> None:
    w, ctx = opened(root=str(tmp_path / "recordings"))
    w._start(name)  # RecordStart itself refuses these at decode; the stage checks again
    assert w.writer is None and w.counters()["refused"] == 1
    assert not any(p.is_file() for p in tmp_path.rglob("*"))
