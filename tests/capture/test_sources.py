"""Frame sources: fake camera backends, files, folders, RGB-D recordings, WebRTC tracks."""

from __future__ import annotations

import asyncio
import json
import re
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from capture.sources.base import SourceError
from capture.sources.image_folder import ImageFolderSource
from capture.sources.rgbd import RGBDFolderSource, RGBDRecorder
from capture.sources.synthetic import SyntheticScene, SyntheticSource
from capture.sources.video_file import VideoFileSource
from capture.sources.webcam import OpenCVCameraSource
from capture.sources.webrtc import WebRTCTrackSource
from capture.types import CameraIntrinsics


def _source_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("source:") and t.is_alive()]


@pytest.fixture(autouse=True)
def no_leaked_threads():
    yield
    deadline = time.monotonic() + 2.0
    while _source_threads() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not _source_threads(), "a source left its reader thread running"


def _numbered(i: int, h: int = 48, w: int = 64) -> np.ndarray:
    """(h, w, 3) uint8 image whose brightness encodes i (0..24) robustly through codecs."""
    img = np.full((h, w, 3), 20 + 9 * i, np.uint8)
    img[: h // 4, : w // 4] = 255
    return img


def _decode(img: np.ndarray) -> int:
    return int(round((float(np.median(img[img.shape[0] // 2 :])) - 20) / 9))


class FakeCapture:
    """cv2.VideoCapture stand-in: ``script`` yields True (frame) / False (failure) per read."""

    def __init__(self, script=None, delay_s: float = 0.0, opened: bool = True,
                 block: threading.Event | None = None) -> None:
        self.script = iter(script) if script is not None else None
        self.delay_s = delay_s
        self.opened = opened
        self.block = block
        self.released = threading.Event()
        self.props: dict[int, float] = {}
        self.n = 0

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self.opened

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def get(self, prop: int) -> float:
        return self.props.get(prop, 0.0)

    def read(self):
        if self.block is not None:
            self.block.wait()
        if self.delay_s:
            time.sleep(self.delay_s)
        ok = True if self.script is None else next(self.script, True)
        if not ok:
            return False, None
        self.n += 1
        return True, _numbered(self.n % 25, 480, 640)

    def release(self) -> None:
        self.released.set()


def test_failure_cap_stops_the_source_with_a_clear_error() -> None:
    cap = FakeCapture(script=[True] + [False] * 100)
    src = OpenCVCameraSource(3, capture_factory=lambda i: cap, max_consecutive_failures=5)
    src.open()
    first = src.read_latest(timeout=1.0)
    assert first is not None and first.frame_id == 0
    deadline = time.monotonic() + 2.0
    while not src.ended and time.monotonic() < deadline:
        time.sleep(0.01)
    assert src.ended and src.read_latest(timeout=0.1) is None
    assert "webcam 3" in src.error and "5 consecutive failed reads" in src.error
    assert src.stats.failures == 5
    src.close()
    assert cap.released.is_set()


def test_isolated_failures_are_tolerated() -> None:
    script = [True, False, False, True, False, True, True] * 3
    cap = FakeCapture(script=script)
    src = OpenCVCameraSource(0, capture_factory=lambda i: cap, max_consecutive_failures=3)
    frames = []
    for f in src.frames():
        frames.append(f)
        if len(frames) == 12:
            break
    assert [f.frame_id for f in frames] == list(range(12)) and src.error is None
    assert src.stats.failures == 9 and cap.released.is_set()


def test_read_latest_gives_the_newest_frame_and_counts_drops() -> None:
    cap = FakeCapture(delay_s=0.004)
    src = OpenCVCameraSource(0, capture_factory=lambda i: cap)
    with src:
        a = src.read_latest(timeout=1.0)
        time.sleep(0.15)  # slow consumer
        captured_before = src.stats.captured
        b = src.read_latest(timeout=1.0)
    assert a is not None and b is not None
    assert b.frame_id >= captured_before - 1 >= a.frame_id + 10
    assert src.stats.dropped >= 10
    assert b.capture_ns > a.capture_ns
    assert b.intrinsics == CameraIntrinsics.from_fov(640, 480)
    assert cap.released.is_set()


def test_open_errors_name_the_device() -> None:
    src = OpenCVCameraSource(7, capture_factory=lambda i: FakeCapture(opened=False))
    with pytest.raises(SourceError, match="webcam 7: could not open"):
        src.open()
    with pytest.raises(SourceError, match="before open"):
        src.read_latest()


def test_close_joins_with_timeout_and_releases_later() -> None:
    gate = threading.Event()
    cap = FakeCapture(block=gate)
    src = OpenCVCameraSource(0, capture_factory=lambda i: cap, join_timeout_s=0.2)
    src.open()
    t0 = time.monotonic()
    assert src.close() is False  # the read is stuck: close gives up after the timeout
    assert 0.15 < time.monotonic() - t0 < 1.5
    assert not cap.released.is_set()
    gate.set()  # the read returns; the thread notices it should stop and releases the device
    assert cap.released.wait(2.0)


def test_given_intrinsics_follow_the_frame_size() -> None:
    given = CameraIntrinsics(1000.0, 1000.0, 639.5, 359.5, 1280, 720)
    src = OpenCVCameraSource(0, capture_factory=lambda i: FakeCapture(), intrinsics=given)
    f = next(iter(src.frames()))
    assert f.intrinsics is not None and (f.intrinsics.width, f.intrinsics.height) == (640, 480)
    assert f.intrinsics.fx == pytest.approx(500.0) and f.intrinsics.cx == pytest.approx(319.5)


@pytest.fixture()
def video(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 50.0, (64, 48))
    assert writer.isOpened()
    for i in range(20):
        writer.write(_numbered(i))
    writer.release()
    return path


def test_video_file_offline_delivers_every_frame_in_order(video: Path) -> None:
    src = VideoFileSource(video)  # as fast as possible, lossless
    src.open()
    got = []
    time.sleep(0.1)  # even a late consumer loses nothing
    while (f := src.read_latest(timeout=2.0)) is not None:
        got.append(f)
        time.sleep(0.002)
    src.close()
    assert [_decode(f.image) for f in got] == list(range(20))
    assert [f.meta["index"] for f in got] == list(range(20))
    assert src.stats.dropped == 0 and src.ended
    assert [_decode(f.image) for f in VideoFileSource(video).frames()] == list(range(20))
    assert got[0].intrinsics == CameraIntrinsics.from_fov(64, 48)


def test_video_file_realtime_is_paced_and_loops(video: Path) -> None:
    src = VideoFileSource(video, realtime=True, loop=True)
    t0 = time.monotonic()
    with src:
        seen = []
        while len(seen) < 30:
            f = src.read_latest(timeout=1.0)
            assert f is not None
            seen.append(f.meta["index"])
    elapsed = time.monotonic() - t0
    assert elapsed > 29 / 50.0 * 0.9  # 50 fps file
    assert 0 in seen[5:], "loops back to the start"


def test_video_file_errors(tmp_path: Path, video: Path) -> None:
    """Every unusable file fails at open with a SourceError naming the file and the reason."""
    with pytest.raises(SourceError, match="nope.mp4: no such file"):
        VideoFileSource(tmp_path / "nope.mp4").open()
    data = video.read_bytes()
    mp4 = tmp_path / "good.mp4"
    writer = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (64, 48))
    for i in range(10):
        writer.write(_numbered(i))
    writer.release()
    rng = np.random.default_rng(0)
    cases = {
        "empty.mp4": (b"", "empty.mp4: the file is empty (0 bytes)"),
        "notes.mp4": (b"not a video at all\n" * 20, "notes.mp4: it is a text file, not a video"),
        "clip.xyz": (rng.integers(0, 256, 4000, dtype=np.uint8).tobytes(),
                     "clip.xyz: not a video OpenCV/FFmpeg can decode (the extension '.xyz' is "
                     "not a video format; expected one of .mp4"),
        "cut.mp4": (mp4.read_bytes()[: len(mp4.read_bytes()) // 2],
                    "cut.mp4: cannot be decoded: the file is corrupt or truncated"),
        "header.avi": (data[:200], "header.avi: cannot be decoded: the file is corrupt"),
    }
    for name, (blob, why) in cases.items():
        (tmp_path / name).write_bytes(blob)
        src = VideoFileSource(tmp_path / name)
        with pytest.raises(SourceError, match=re.escape(why)):
            src.open()
        assert not src.is_open
        with pytest.raises(SourceError, match=re.escape(why)):
            list(VideoFileSource(tmp_path / name).frames())
    # the name does not matter when the bytes are a video
    (tmp_path / "video.xyz").write_bytes(data)
    assert len(list(VideoFileSource(tmp_path / "video.xyz").frames())) == 20


def test_video_file_broken_midway_ends_at_the_frame_it_names(tmp_path: Path, video: Path,
                                                             caplog) -> None:  # noqa: ANN001
    cut = tmp_path / "cut.avi"
    data = video.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])  # the index still says 20 frames
    src = VideoFileSource(cut)
    got = [_decode(f.image) for f in src.frames()]
    assert 1 <= len(got) <= 15 and got == list(range(len(got)))
    n = len(got)
    assert src.error == (f"video {cut}: frames {n}-19 of 20 cannot be decoded (the file is "
                         f"truncated or corrupt from frame {n} on); the stream ended after frame "
                         f"{n - 1}")
    assert src.ended and any("cannot be decoded" in r.message for r in caplog.records)
    threaded = VideoFileSource(cut)
    with threaded:
        seen = []
        while (f := threaded.read_latest(timeout=2.0)) is not None:
            seen.append(f.frame_id)
    assert seen == list(range(n)) and threaded.error == src.error
    looped = VideoFileSource(cut, loop=True)  # loops over the decodable part
    first = [f.meta["index"] for _, f in zip(range(n + 3), looped.frames(), strict=False)]
    assert first == [*range(n), 0, 1, 2]


def test_image_folder_natural_order_and_bad_files(tmp_path: Path) -> None:
    for i in (1, 2, 10, 3):
        cv2.imwrite(str(tmp_path / f"img{i}.png"), _numbered(i))
    (tmp_path / "img5.png").write_bytes(b"broken")
    cv2.imwrite(str(tmp_path / "img7.png"), np.zeros((10, 10, 3), np.uint8))
    (tmp_path / "notes.txt").write_text("ignored")
    src = ImageFolderSource(tmp_path)
    got = list(src.frames())
    assert [_decode(f.image) for f in got] == [1, 2, 3, 10]
    assert [f.frame_id for f in got] == [0, 1, 2, 3]
    assert src.stats.failures == 2  # img5 unreadable, img7 of another size
    assert Path(got[-1].meta["path"]).name == "img10.png"
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="no images"):
        ImageFolderSource(tmp_path / "empty").open()
    with pytest.raises(SourceError, match="not a folder"):
        ImageFolderSource(tmp_path / "missing").open()


def test_image_folder_threaded_lossless(tmp_path: Path) -> None:
    for i in range(6):
        cv2.imwrite(str(tmp_path / f"{i:03d}.jpg"), _numbered(i))
    src = ImageFolderSource(tmp_path)
    with src:
        got = []
        while (f := src.read_latest(timeout=2.0)) is not None:
            got.append(_decode(f.image))
    assert got == list(range(6))


def test_rgbd_round_trip(tmp_path: Path) -> None:
    scene = SyntheticScene("box1", width=160, height=120)
    rec = tmp_path / "rec"
    originals = list(SyntheticSource(scene, n_frames=3).frames())
    with RGBDRecorder(rec, scene.intrinsics, fps=scene.fps,
                      world_from_camera=scene.world_from_camera) as r:
        for f in originals:
            r.write_frame(f)
    header = json.loads((rec / "intrinsics.json").read_text())
    assert header["format"] == "dancingbox-rgbd/1" and header["depth_unit_m"] == 0.001
    back = list(RGBDFolderSource(rec).frames())
    assert len(back) == 3
    for a, b in zip(originals, back, strict=True):
        np.testing.assert_array_equal(a.image, b.image)
        assert b.depth is not None and b.depth.dtype == np.float32
        assert np.abs(b.depth - a.depth).max() <= 0.0005 + 1e-6
        assert b.meta["recorded_ns"] == a.capture_ns
        np.testing.assert_allclose(b.world_from_camera, scene.world_from_camera)
    assert back[0].intrinsics == scene.intrinsics
    # unknown depth round-trips as 0
    bad = originals[0].depth.copy()
    bad[:5] = np.nan
    with pytest.raises(FileExistsError):
        RGBDRecorder(rec, scene.intrinsics)
    with RGBDRecorder(tmp_path / "rec2", scene.intrinsics) as r:
        r.write(originals[0].image, bad)
    assert (next(iter(RGBDFolderSource(tmp_path / "rec2").frames())).depth[:5] == 0).all()


def test_rgbd_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="no intrinsics.json"):
        RGBDFolderSource(tmp_path).open()
    (tmp_path / "intrinsics.json").write_text('{"fx": 1}')
    with pytest.raises(SourceError, match="intrinsics.json: malformed"):
        RGBDFolderSource(tmp_path).open()
    intr = CameraIntrinsics.from_fov(32, 24)
    with RGBDRecorder(tmp_path / "r", intr) as r:
        r.write(np.zeros((24, 32, 3), np.uint8), np.ones((24, 32)))
        r.write(np.zeros((24, 32, 3), np.uint8), np.ones((24, 32)))
    (tmp_path / "r" / "depth" / "000000.png").unlink()
    src = RGBDFolderSource(tmp_path / "r", max_consecutive_failures=1)
    with pytest.raises(SourceError, match="000000.png: missing"):
        list(src.frames())


class NumberedTrack:
    """A synthetic aiortc video track: ``n`` numbered frames, then the track ends."""

    def __new__(cls, n: int, yuv: bool = False):
        from aiortc import VideoStreamTrack

        class _Track(VideoStreamTrack):
            def __init__(self) -> None:
                super().__init__()
                self.i = 0

            async def recv(self):
                import av
                from aiortc.mediastreams import MediaStreamError

                if self.i >= n:
                    self.stop()
                    raise MediaStreamError
                await asyncio.sleep(0.005)
                frame = av.VideoFrame.from_ndarray(_numbered(self.i), format="bgr24")
                if yuv:
                    frame = frame.reformat(format="yuv420p")
                frame.pts, self.i = self.i, self.i + 1
                return frame

        return _Track()


def test_webrtc_track_source_own_loop() -> None:
    src = WebRTCTrackSource(NumberedTrack(8, yuv=True))
    frames = list(src.frames())
    assert [_decode(f.image) for f in frames] == list(range(8))
    assert [f.meta["pts"] for f in frames] == list(range(8))
    assert frames[0].image.shape == (48, 64, 3)
    assert frames[0].intrinsics == CameraIntrinsics.from_fov(64, 48)
    assert src.ended


def test_webrtc_track_source_on_the_peer_connections_loop() -> None:
    loop = asyncio.new_event_loop()
    runner = threading.Thread(target=loop.run_forever, daemon=True)
    runner.start()
    try:
        src = WebRTCTrackSource(NumberedTrack(15), loop=loop)
        with src:
            got = []
            while (f := src.read_latest(timeout=2.0)) is not None:
                got.append(_decode(f.image))
                time.sleep(0.02)  # slower than the track: read-latest skips frames
        assert got[-1] == 14 and got == sorted(got) and len(got) < 15
        assert src.stats.dropped > 0 and src.ended
        # closing while the track is still sending
        src2 = WebRTCTrackSource(NumberedTrack(10_000), loop=loop)
        src2.open()
        assert src2.read_latest(timeout=2.0) is not None
        assert src2.close() is True
    finally:
        loop.call_soon_threadsafe(loop.stop)
        runner.join(2.0)
        loop.close()


def test_webrtc_rejects_audio_tracks() -> None:
    class Audio:
        kind = "audio"

    with pytest.raises(ValueError, match="video track"):
        WebRTCTrackSource(Audio())


def _take_all(src, seconds: float) -> list:  # noqa: ANN001
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        f = src.read_latest(timeout=0.05)
        if f is not None:
            out.append(f)
    return out


def test_rate_cap_leaves_out_a_fast_cameras_extra_frames() -> None:
    """A camera at ~100 fps capped at 25 delivers about 25 fps; the others are read (a device
    must be drained) and counted as limited, none reaches the consumer."""
    cap = FakeCapture(delay_s=0.01)
    src = OpenCVCameraSource(0, capture_factory=lambda i: cap)
    src.max_fps = 25.0
    with src:
        frames = _take_all(src, 0.6)
    gaps = np.diff([f.capture_ns for f in frames]) / 1e9
    assert 8 <= len(frames) <= 20, len(frames)
    assert gaps.min() >= 0.8 / 25 - 1e-3
    assert src.stats.limited >= len(frames) and src.stats.skipped == 0
    assert src.stats.captured >= src.stats.limited + len(frames)


def test_rate_cap_skips_synthetic_frames_unrendered() -> None:
    """The synthetic scene at 60 fps capped at 30: every other frame, never rendered, and the
    frame ids keep the scene's numbering (frame i is at i / fps)."""
    scene = SyntheticScene("box1", width=160, height=120, fps=60)
    rendered: list[int] = []
    real = scene.render_grab

    def render_grab(i: int):  # noqa: ANN202
        rendered.append(i)
        return real(i)

    scene.render_grab = render_grab  # type: ignore[method-assign]
    src = SyntheticSource(scene, realtime=True, max_fps=30.0)
    with src:
        frames = _take_all(src, 0.5)
    ids = [f.frame_id for f in frames]
    assert len(ids) >= 8 and set(np.diff(ids)) == {2}, ids
    assert all(f.meta["t_s"] == pytest.approx(f.frame_id / 60) for f in frames)
    assert len(rendered) <= len(ids) + 1  # only the delivered frames were drawn
    assert src.stats.skipped == src.stats.limited >= len(ids) - 1


def test_rate_cap_keeps_a_camera_at_the_cap_whole_and_is_off_when_lossless() -> None:
    """A 30 fps source capped at 30 loses nothing (the cap allows 0.8 of its interval), and
    lossless (offline) mode ignores the cap."""
    scene = SyntheticScene("box1", width=160, height=120, fps=30)
    src = SyntheticSource(scene, realtime=True, max_fps=30.0)
    with src:
        frames = _take_all(src, 0.5)
    assert src.stats.limited == 0 and set(np.diff([f.frame_id for f in frames])) == {1}
    src = SyntheticSource(SyntheticScene("box1", width=160, height=120), realtime=False,
                          n_frames=5, max_fps=1.0)
    with src:
        ids = [src.read_latest(timeout=1.0).frame_id for _ in range(5)]
    assert ids == [0, 1, 2, 3, 4] and src.stats.limited == 0
