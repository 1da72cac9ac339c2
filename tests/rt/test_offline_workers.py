"""Offline replay with the capture chain in a child process (``workers=2``): the same messages
in the same order as one process, errors from the child surface here, and an early stop
leaves no process behind. No timing is asserted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rt.offline import CaptureChain, FrameSource, ReplayStats, _prefetched, replay


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    from bench.offline import render_clip

    path = tmp_path_factory.mktemp("clip") / "clip.mp4"
    clicks, _ = render_clip(path, seconds=1.0, fps=30.0, width=320, height=240,
                            preset="humanoid6", occluder=False)
    return path, clicks


def _events(clip: tuple[Path, str], workers: int, stats: ReplayStats | None = None) -> list:
    from capture.prompts import parse_clicks
    from rt.control import clicks_to_messages

    path, clicks = clip
    source = FrameSource({"source": "file", "path": str(path)}, depth=False)
    return list(replay(source, clicks_to_messages(clicks, 0),
                       part_names=parse_clicks(clicks).names, use_depth=False,
                       workers=workers, stats=stats))


def _same(a: object, b: object) -> bool:
    """Messages equal but for their stamps and capture times (this run's clock; the caller
    compares the capture times against each run's first frame)."""
    import dataclasses

    if isinstance(a, dict):
        return a == b
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        if f.name == "stamps":
            assert [s for s, _ in a.stamps] == [s for s, _ in b.stamps]
            continue
        if f.name == "capture_ns":
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not (isinstance(y, np.ndarray) and x.dtype == y.dtype and np.array_equal(x, y)):
                return False
        elif x != y:
            return False
    return True


def test_two_workers_give_the_one_process_messages_in_order(clip) -> None:  # noqa: ANN001
    one, s1 = ReplayStats(), ReplayStats()
    a = _events(clip, 1, one)
    b = _events(clip, 2, s1)
    assert [s for s, _ in a] == [s for s, _ in b]
    assert {"video", "masks", "tracks", "boxes_cam", "boxes", "camera"} <= {s for s, _ in a}
    # capture_ns follows each run's own decode clock: compare the clip's timeline
    t0a = next(m.capture_ns for s, m in a if s == "video")
    t0b = next(m.capture_ns for s, m in b if s == "video")
    for (stream, x), (_, y) in zip(a, b, strict=True):
        if stream == "camera":
            assert x == y
            continue
        assert x.capture_ns - t0a == y.capture_ns - t0b
        assert _same(x, y), stream
    assert one.frames == s1.frames == 30 and (one.workers, s1.workers) == (1, 2)
    assert set(s1.proc_ms) == set(one.proc_ms) == {"track", "box"}
    assert len(s1.proc_ms["track"]) == 30 and set(s1.cpu_s) == {"main", "chain"}


def test_a_failing_chain_raises_here(tmp_path: Path) -> None:
    bad = tmp_path / "not-a-video.mp4"
    bad.write_bytes(b"no video in here")
    chain = CaptureChain(FrameSource({"source": "file", "path": str(bad)}, depth=False), [])
    with pytest.raises(RuntimeError, match="capture chain"):
        list(chain.replay())
    assert chain.child.poll() is not None


def test_an_early_stop_ends_the_child(clip) -> None:  # noqa: ANN001
    from capture.prompts import parse_clicks
    from rt.control import clicks_to_messages

    path, clicks = clip
    chain = CaptureChain(FrameSource({"source": "file", "path": str(path)}, depth=False),
                         clicks_to_messages(clicks, 0), part_names=parse_clicks(clicks).names,
                         use_depth=False)
    events = chain.replay()
    assert next(events)[0] == "video"
    events.close()
    assert chain.child.poll() is not None


def test_prefetched_keeps_order_and_raises_in_order() -> None:
    assert list(_prefetched(iter(range(50)), ahead=3)) == list(range(50))

    def broken():  # noqa: ANN202
        yield 1
        yield 2
        raise ValueError("decoder broke")

    got = []
    with pytest.raises(ValueError, match="decoder broke"):
        for x in _prefetched(broken()):
            got.append(x)
    assert got == [1, 2]


def test_mask_table_lookup_matches_numpy() -> None:
    from rt.stages.convert import labels_to_message

    rng = np.random.default_rng(3)
    labels = rng.integers(0, 256, (37, 53)).astype(np.uint8)
    lut = np.zeros(256, np.uint8)
    lut[1:9] = np.array([2, 0, 1, 3, 4, 5, 6, 7]) + 1
    ref = np.minimum(lut[labels], 8).astype(np.uint8)
    assert np.array_equal(labels_to_message(labels, 0, 0, lut=lut).labels, ref)
    assert np.array_equal(labels_to_message(labels, 0, 0).labels, np.minimum(labels, 8))
    wide = rng.integers(0, 12, (5, 7)).astype(np.int64)
    assert np.array_equal(labels_to_message(wide, 0, 0).labels, np.minimum(wide, 8))
