"""The one interface every frame source implements (like lerobot's ``cameras/``).

Lifecycle: ``open()`` opens the backend and starts a reader thread; ``read_latest(timeout)``
returns the newest frame not returned yet (older unread frames are dropped and counted), or
None on timeout / when the source has ended or failed; ``close()`` stops the thread, joins it
with a timeout and releases the backend. ``frames()`` is the non-threaded mode for offline
work and evaluation: every frame in order, no pacing, no drops, deterministic.

Rate cap (``max_fps``, threaded read-latest mode only): the reader delivers a frame only when
it comes at least 0.8 / ``max_fps`` s after the last one it delivered (so a 60 fps camera
capped at 30 delivers every other frame, and a 30 fps one with some jitter all of its frames);
the others are counted in ``stats.limited`` and never reach the consumer, so no conversion,
message or transport is spent on them. A source whose next frame can be left out without
reading it (``_skip``: the synthetic scene, which then does not render it) skips it at its
tick; the others (cameras, files) read it and drop it at once.

Lossless threaded mode (``lossless=True``, e.g. a video file processed as fast as possible):
the reader blocks until the consumer has taken each frame, so ``read_latest`` returns every
frame in order (nothing is dropped) — "latest" then means "next".

Failures: a read that fails (backend returns None or raises) counts towards
``max_consecutive_failures``; a good read resets the count; at the cap the source stops and
``error`` names what went wrong. End of a finite stream (file, folder, track) sets ``ended``;
a backend that ends abnormally (a truncated file) raises ``EndOfStream(message)`` and the
message becomes ``error`` (logged once as a warning) -- the frames before it were delivered.
``live`` sources (cameras) are devices that can come back after a failure: the capture stage
closes and reopens them (:mod:`rt.stages.capture_stage`); finite sources are not retried.

Backends subclass :class:`FrameSource` and implement ``_open_backend``, ``_read`` (return a
:class:`Grab`, None on a failed read, raise :class:`EndOfStream` at the end) and
``_close_backend``. The base class stamps ``frame_id`` (from 0) and ``capture_ns``
(``time.monotonic_ns()`` right after the read, unless the backend stamped it).
"""

from __future__ import annotations

import logging
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from capture.types import CameraIntrinsics, CapturedFrame, GroundTruth

log = logging.getLogger(__name__)


class SourceError(RuntimeError):
    """A source could not be opened or used; the message names the source and the reason."""


class EndOfStream(Exception):  # noqa: N818 - control flow, not an error
    """Raised by a backend's ``_read`` when a finite stream has no more frames. A message
    means it ended abnormally (e.g. the rest of a file cannot be decoded); it names where."""


@dataclass
class Grab:
    """What a backend read: image (H, W, 3) uint8 BGR and optional extras (see CapturedFrame)."""

    image: np.ndarray
    depth: np.ndarray | None = None
    capture_ns: int | None = None
    world_from_camera: np.ndarray | None = None
    gt: GroundTruth | None = None
    meta: dict[str, object] = field(default_factory=dict)


@dataclass
class SourceStats:
    """Counters of a source: frames read, dropped unread (read-latest mode), failed reads,
    frames left out by the rate cap (``max_fps``; skipped unread or read and dropped)."""

    captured: int = 0
    dropped: int = 0
    limited: int = 0
    skipped: int = 0  # of ``limited``: left out without being read (``_skip``)
    failures: int = 0
    consecutive_failures: int = 0


class FrameSource(ABC):
    """Base class of all sources. See the module docstring for the contract.

    name: for messages; max_consecutive_failures: stop after this many failed reads in a row;
    join_timeout_s: how long ``close`` waits for the reader thread; lossless: deliver every
    frame in order (the reader waits for the consumer) instead of read-latest; pace_fps: when
    set, the reader thread delivers at most this many frames per second (real-time replay of
    files and synthetic scenes); max_fps: the rate cap (module docstring; None or 0: off;
    may be set after construction, before ``open``).
    """

    #: A device that can be unplugged and come back (a camera): worth reopening after a failure.
    live: ClassVar[bool] = False

    def __init__(self, name: str, *, max_consecutive_failures: int = 30,
                 join_timeout_s: float = 2.0, lossless: bool = False,
                 pace_fps: float | None = None, max_fps: float | None = None) -> None:
        if max_consecutive_failures < 1:
            raise ValueError("max_consecutive_failures must be >= 1")
        if pace_fps is not None and not pace_fps > 0:
            raise ValueError(f"{name}: pace fps must be > 0, got {pace_fps}")
        self.name = name
        self.max_consecutive_failures = max_consecutive_failures
        self.join_timeout_s = join_timeout_s
        self.lossless = lossless
        self.pace_fps = pace_fps
        self.max_fps = max_fps
        self._last_ns: int | None = None  # the last delivered frame's tick or capture time
        self.stats = SourceStats()
        self.error: str | None = None
        self._ended = threading.Event()
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._slots: deque[CapturedFrame] = deque()
        self._thread: threading.Thread | None = None
        self._backend_open = False
        self._close_on_exit = False
        self._next_id = 0

    # ------------------------------------------------------------------ backend hooks

    @abstractmethod
    def _open_backend(self) -> None:
        """Open the device/file; raise SourceError naming what is wrong."""

    @abstractmethod
    def _read(self) -> Grab | None:
        """Read one frame (may block); None = failed read; raise EndOfStream at the end."""

    @abstractmethod
    def _close_backend(self) -> None:
        """Release the device/file (called once)."""

    def _skip(self) -> bool:
        """Leave the next frame out without reading it (the rate cap); True when done. The
        default cannot (the frame is read and dropped instead)."""
        return False

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        """The camera's intrinsics when known (after open for most backends)."""
        return None

    # ------------------------------------------------------------------ public API

    @property
    def is_open(self) -> bool:
        return self._thread is not None

    @property
    def ended(self) -> bool:
        """True once the stream ended or the source failed (see ``error``)."""
        return self._ended.is_set()

    def open(self) -> None:
        """Open the backend and start the reader thread."""
        if self._thread is not None:
            raise SourceError(f"{self.name}: already open")
        self._reset()
        self._open_backend()
        self._backend_open = True
        self._thread = threading.Thread(target=self._reader, name=f"source:{self.name}",
                                        daemon=True)
        self._thread.start()

    def probe(self) -> None:
        """Open the backend and release it again: raises SourceError now when the source
        cannot be used (a corrupt file), without starting anything."""
        if self._thread is not None:
            raise SourceError(f"{self.name}: probe() while open")
        self._open_backend()
        self._backend_open = True
        self._release()

    def read_latest(self, timeout: float | None = 1.0) -> CapturedFrame | None:
        """The newest frame not returned yet (lossless mode: the next frame in order).

        Waits up to ``timeout`` seconds (None = forever) for one; returns None on timeout, or
        at once when the source has ended or failed and nothing is left.
        """
        if self._thread is None:
            raise SourceError(f"{self.name}: read_latest before open()")
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._slots:
                if self._ended.is_set():
                    return None
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(left)
            frame = self._slots.popleft()
            self._cond.notify_all()
            return frame

    def frames(self) -> Iterator[CapturedFrame]:
        """Every frame in order without a thread (offline/eval). Opens and closes the backend
        itself; not allowed while the threaded mode is open."""
        if self._thread is not None:
            raise SourceError(f"{self.name}: frames() while open() is running; close() first")
        self._reset()
        self._open_backend()
        self._backend_open = True
        try:
            while True:
                try:
                    frame = self._read_one()
                except EndOfStream as end:
                    self._end(end)
                    return
                if frame is None:
                    if self.error is not None:
                        raise SourceError(self.error)
                    continue
                yield frame
        finally:
            self._release()

    def close(self) -> bool:
        """Stop the reader, join it (``join_timeout_s``), release the backend. Returns False if
        the thread did not stop in time (the thread then releases the backend itself)."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        thread, self._thread = self._thread, None
        joined = True
        if thread is not None:
            thread.join(self.join_timeout_s)
            if thread.is_alive():
                joined = False
                self._close_on_exit = True
                log.warning("%s: reader thread did not stop within %.1f s", self.name,
                            self.join_timeout_s)
        if joined:
            self._release()
        self._ended.set()
        return joined

    def __enter__(self) -> FrameSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _reset(self) -> None:
        self.stats = SourceStats()
        self.error = None
        self._ended.clear()
        self._stop.clear()
        self._slots.clear()
        self._close_on_exit = False
        self._next_id = 0
        self._last_ns = None

    def _limited(self, t_ns: int) -> bool:
        """Would a frame at ``t_ns`` come too soon after the last delivered one (rate cap)?"""
        if not self.max_fps or self.lossless or self._last_ns is None:
            return False
        return t_ns - self._last_ns < 0.8e9 / self.max_fps

    def _release(self) -> None:
        if self._backend_open:
            self._backend_open = False
            try:
                self._close_backend()
            except Exception as exc:  # noqa: BLE001 - closing must not raise
                log.warning("%s: error while closing: %s", self.name, exc)

    def _read_one(self) -> CapturedFrame | None:
        """One backend read turned into a frame; None after a failed read (counted; sets
        ``error`` at the cap). Raises EndOfStream."""
        try:
            grab = self._read()
            problem = "read returned no frame" if grab is None else None
        except EndOfStream:
            raise
        except SourceError as exc:  # the backend's own words (they name the frame/file)
            grab, problem = None, str(exc)
        except Exception as exc:  # noqa: BLE001 - a failing backend must not kill the reader
            grab, problem = None, f"{type(exc).__name__}: {exc}"
        if grab is None:
            self.stats.failures += 1
            self.stats.consecutive_failures += 1
            if self.stats.consecutive_failures >= self.max_consecutive_failures:
                self.error = (f"{self.name}: {self.stats.consecutive_failures} consecutive failed "
                              f"reads (last: {problem})")
            return None
        stamp = grab.capture_ns if grab.capture_ns is not None else time.monotonic_ns()
        self.stats.consecutive_failures = 0
        self.stats.captured += 1
        frame = CapturedFrame(self._next_id, stamp, grab.image, grab.depth, self.intrinsics,
                              grab.world_from_camera, grab.gt, grab.meta)
        self._next_id += 1
        return frame

    def _end(self, end: EndOfStream) -> None:
        """End of stream; an abnormal one (with a message) becomes ``error`` and is logged."""
        if str(end):
            self.error = str(end)
            log.warning("%s", self.error)
        self._ended.set()

    def _reader(self) -> None:
        t0 = time.monotonic()
        try:
            while not self._stop.is_set():
                tick = None  # a paced frame's due time (ns): what the rate cap compares
                if self.pace_fps is not None:
                    due = t0 + self._next_id / self.pace_fps
                    if self._stop.wait(max(0.0, due - time.monotonic())):
                        break
                    tick = round(due * 1e9)
                    if self._limited(tick) and self._skip():
                        self.stats.limited += 1
                        self.stats.skipped += 1
                        self._next_id += 1  # frame ids keep counting the source's frames
                        continue
                try:
                    frame = self._read_one()
                except EndOfStream as end:
                    self._end(end)
                    break
                if frame is None:
                    if self.error is not None:
                        log.error("%s", self.error)
                        break
                    continue
                t = frame.capture_ns if tick is None else tick
                if self._limited(t):
                    self.stats.limited += 1
                    continue
                self._last_ns = t
                with self._cond:
                    if self.lossless:
                        while len(self._slots) >= 2 and not self._stop.is_set():
                            self._cond.wait(0.1)
                    elif self._slots:
                        self.stats.dropped += len(self._slots)
                        self._slots.clear()
                    self._slots.append(frame)
                    self._cond.notify_all()
        finally:
            self._ended.set()
            with self._cond:
                self._cond.notify_all()
            if self._close_on_exit:
                self._release()
