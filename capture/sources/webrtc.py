"""A phone/browser camera over WebRTC: frames from an aiortc video ``MediaStreamTrack``.

The web page and signalling are elsewhere; this source takes the track that
``RTCPeerConnection.on("track")`` hands over and turns its ``av.VideoFrame`` objects into
CapturedFrames. Tracks of a live peer connection belong to that connection's event loop: pass
it as ``loop`` and the reader thread waits on ``track.recv()`` scheduled there. Without a
loop (a standalone track, tests) the source runs its own event loop in the reader thread
(or, for ``frames()``, in the calling thread, which must not be running an event loop).
The track ends (``MediaStreamError``) -> the source ends. Closing the source does not stop the
track unless ``stop_track=True`` (the peer connection owns it).

Intrinsics: the ones given (rescaled to the frame size), else the default 60 degree field of
view for the first frame's size. ``meta`` holds the frame's ``pts`` and ``time_base``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
from typing import Any

import numpy as np

from capture.sources.base import EndOfStream, FrameSource, Grab
from capture.sources.webcam import fit_intrinsics
from capture.types import CameraIntrinsics


class WebRTCTrackSource(FrameSource):
    """track: an aiortc video MediaStreamTrack; loop: the event loop that owns the track (None:
    own loop); intrinsics: known intrinsics; poll_s: how often a waiting reader checks for
    close; stop_track: stop the track on close."""

    def __init__(self, track: Any, *, loop: asyncio.AbstractEventLoop | None = None,
                 intrinsics: CameraIntrinsics | None = None, hfov_deg: float = 60.0,
                 poll_s: float = 0.2, stop_track: bool = False, **kwargs: Any) -> None:
        if getattr(track, "kind", "video") != "video":
            raise ValueError(f"WebRTCTrackSource: needs a video track, got kind={track.kind!r}")
        super().__init__(f"webrtc track {getattr(track, 'id', '?')}", **kwargs)
        self.track = track
        self.hfov_deg = hfov_deg
        self.poll_s = poll_s
        self.stop_track = stop_track
        self._given = intrinsics
        self._intr: CameraIntrinsics | None = None
        self._ext_loop = loop
        self._own_loop: asyncio.AbstractEventLoop | None = None
        self._pending: Any = None  # asyncio.Task (own loop) or concurrent Future (external)

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        return self._intr

    def _open_backend(self) -> None:
        if self._ext_loop is None:
            self._own_loop = asyncio.new_event_loop()
        self._pending = None

    def _next_frame(self) -> Any:
        """Wait for the track's next av.VideoFrame, polling for close; raises EndOfStream."""
        from aiortc.mediastreams import MediaStreamError

        while not self._stop.is_set():
            if self._own_loop is not None:
                if self._pending is None:
                    self._pending = self._own_loop.create_task(self.track.recv())
                self._own_loop.run_until_complete(asyncio.wait({self._pending},
                                                               timeout=self.poll_s))
                done = self._pending.done()
            else:
                assert self._ext_loop is not None
                if self._ext_loop.is_closed():
                    raise EndOfStream
                if self._pending is None:
                    self._pending = asyncio.run_coroutine_threadsafe(self.track.recv(),
                                                                     self._ext_loop)
                try:
                    self._pending.result(self.poll_s)
                except (concurrent.futures.TimeoutError, TimeoutError):
                    continue
                except BaseException:  # noqa: BLE001 - re-raised below via .exception()
                    pass
                done = True
            if not done:
                continue
            fut, self._pending = self._pending, None
            if fut.cancelled():
                raise EndOfStream
            exc = fut.exception()
            if isinstance(exc, MediaStreamError):
                raise EndOfStream
            if exc is not None:
                raise exc
            return fut.result()
        raise EndOfStream

    def _read(self) -> Grab:
        frame = self._next_frame()
        image = np.ascontiguousarray(frame.to_ndarray(format="bgr24"))
        h, w = image.shape[:2]
        if self._intr is None or (self._intr.width, self._intr.height) != (w, h):
            self._intr = fit_intrinsics(self._given, w, h, self.hfov_deg)
        tb = getattr(frame, "time_base", None)
        return Grab(image=image, meta={"pts": frame.pts, "time_base": str(tb) if tb else None})

    def _close_backend(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.cancel()
        if self.stop_track:
            self.track.stop()
        if self._own_loop is not None:
            loop, self._own_loop = self._own_loop, None
            if pending is not None and not pending.done():
                try:
                    loop.run_until_complete(asyncio.wait({pending}, timeout=1.0))
                except RuntimeError:
                    pass
            loop.close()
