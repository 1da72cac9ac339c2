"""Capture stage: a frame source -> ``video`` (VideoFrame, pixels as a zero-copy part).

Params: the source map of :func:`rt.sources.build_source` (``source``, ``path``, ...), plus
``depth`` (send the source's depth when it has one; default true), ``realtime`` (pace
files and the synthetic scene at their frame rate; default true in the live graph),
``max_fps`` (the source's rate cap, below; 0 or absent: every frame), ``retry_s`` /
``retry_max_s`` (reconnect back-off of a camera, below) and ``stall_s``.

Rate cap (``max_fps``; the live graph's default is :data:`rt.graph.CAPTURE_MAX_FPS`, 30): a
source faster than that (a 60 fps camera) delivers only the frames at least 0.8 / max_fps s
apart (:class:`capture.sources.base.FrameSource`); the rest are counted as
``source_limited`` (``source_skipped``: those of them never read, e.g. not rendered) and
cost no conversion, no message and no transport. The track stage processes at most the
frames its 20 fps box grid needs (two in three at 30 fps), so of a 60 fps stream four frames
in six would reach it only to be dropped, while their conversion and copies take CPU from
the stages on the way to the skeleton. The synthetic scene does not even render a frame the
cap leaves out.

The source's reader thread keeps only the newest frame (read-latest); frames it dropped
before this stage took them are reported as ``source_dropped``. ``capture_ns`` is the
source's stamp, taken right after the read, and is never changed downstream. A restarted
capture stage continues the frame numbering (its snapshot holds the next ``frame_id``), so
frame ids stay unique within a run.

A camera (a ``live`` source) that is missing at start, fails (its failure cap), or delivers
nothing for ``stall_s`` (a hung driver) is closed and reopened with back-off: ``retry_s``
doubling up to ``retry_max_s``, forever, while the stage keeps running (controls, reports).
Each failure reason is logged when it changes and at most every :data:`LOG_EVERY_S`
otherwise; counters ``source_retries`` (open attempts), ``source_reconnects`` (successful
reopens) and ``source_down`` (1 while it is away); frame numbering continues after a
reconnect. A finite source (file, folder) that cannot be opened or ends -- normally, or
because the rest of the file is undecodable -- is not retried: the reason is logged once and
the stage reports ``ended``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any, ClassVar

from rt.stages.convert import frame_to_message
from rt.worker import Emit, Worker, WorkerContext

# --- defaults, with the reason for each value
RETRY_S = 0.5  # first reopen after a camera failure: a replug takes about a second
RETRY_MAX_S = 5.0  # back-off cap: a camera plugged back in is found within 5 s
STALL_S = 5.0  # no frame for this long from a camera = gone (some drivers hang in read())
LOG_EVERY_S = 30.0  # a failure that keeps repeating is logged again at most this often
CLOSE_JOIN_S = 1.0  # reader join when dropping a failed camera (a hung read is left behind)


class CaptureWorker(Worker):
    OUTPUTS: ClassVar[tuple[str, ...]] = ("video",)
    SOURCE: ClassVar[bool] = True

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.source = None
        self.depth = bool(params.get("depth", True))
        self.retry_s = float(params.get("retry_s", RETRY_S))
        self.retry_max_s = max(float(params.get("retry_max_s", RETRY_MAX_S)), self.retry_s)
        self.stall_s = float(params.get("stall_s", STALL_S))
        self._done = False
        self.next_id = 0  # the next frame id to publish (restored after a restart)
        self.base = 0  # frame id of the current source life's frame 0
        self.down_since: float | None = None  # a live source is away since (monotonic s)
        self.retry_at = 0.0
        self.delay = self.retry_s
        self.last_frame_t = 0.0
        self._said = ("", 0.0)  # (last failure reason logged, when)
        self.totals = {"captured": 0, "source_dropped": 0, "source_failures": 0,
                       "source_limited": 0, "source_skipped": 0}
        self.stats = {"source_retries": 0, "source_reconnects": 0}

    # ------------------------------------------------------------------ lifecycle

    def open(self, ctx: WorkerContext) -> None:
        super().open(ctx)
        from rt.sources import SourceConfigError

        try:
            self.source = self._make_source()
        except SourceConfigError as e:  # nothing to retry: say so once and idle as ended
            self._end(f"cannot start: {e}")
            return
        self._open_source()

    def _make_source(self):  # noqa: ANN202 - a capture.sources FrameSource
        """A fresh source object (also for each reconnect: a reader thread stuck in a hung
        driver call keeps the old one, and releases it when the call returns)."""
        from rt.sources import build_source

        src = build_source(self.params, realtime=bool(self.params.get("realtime", True)),
                           probe=False)
        src.max_fps = float(self.params.get("max_fps") or 0.0) or None
        return src

    def _open_source(self) -> bool:
        from capture.sources.base import SourceError

        try:
            self.source.open()
        except SourceError as e:
            if not self.source.live:
                self._end(f"cannot open the source: {e} (not retried)")
                return False
            self._away(str(e))
            return False
        now = time.monotonic()
        self.base = self.next_id
        self.last_frame_t = now
        if self.down_since is not None:
            self.stats["source_reconnects"] += 1
            self.log(f"{self.source.name} is back after {now - self.down_since:.1f} s "
                     f"({self.stats['source_retries']} attempts in all); frame numbering goes "
                     f"on at {self.next_id}")
        self.down_since = None
        self.delay = self.retry_s
        self._said = ("", 0.0)
        return True

    def _away(self, reason: str) -> None:
        """A live source is unavailable: schedule the next reopen (back-off), log rate-limited."""
        now = time.monotonic()
        if self.down_since is None:
            self.down_since = now
        wait = self.delay
        self.retry_at = now + wait
        self.delay = min(self.delay * 2, self.retry_max_s)
        last, when = self._said
        if reason != last or now - when >= LOG_EVERY_S:
            self._said = (reason, now)
            if reason != last:
                stop = " " if reason.endswith(("?", ".")) else ". "
                self.log(f"{reason}{stop}Retrying in {wait:g} s (then every "
                         f"{self.retry_max_s:g} s at most); the rest of the pipeline keeps "
                         "running")
            else:
                away = now - self.down_since
                self.log(f"{self.source.name} still unavailable after {away:.0f} s "
                         f"({self.stats['source_retries']} attempts; last: {reason}); retrying "
                         f"every {self.retry_max_s:g} s")

    def _lost(self, reason: str) -> None:
        """A live source that was delivering stopped: drop it and start reconnecting."""
        st = self.source.stats
        for k, v in (("captured", st.captured), ("source_dropped", st.dropped),
                     ("source_failures", st.failures), ("source_limited", st.limited),
                     ("source_skipped", st.skipped)):
            self.totals[k] += v
        self.source.join_timeout_s = min(self.source.join_timeout_s, CLOSE_JOIN_S)
        self.source.close()
        self._away(f"{self.source.name} lost after frame {self.next_id - 1}: {reason}")

    def _end(self, text: str) -> None:
        self._done = True
        self.log(text)

    # ------------------------------------------------------------------ frames

    def produce(self, timeout_s: float) -> Iterable[Emit]:
        if self._done or self.source is None:
            return ()
        if self.down_since is not None:
            now = time.monotonic()
            if now < self.retry_at:
                time.sleep(max(0.0, min(timeout_s, self.retry_at - now)))
                return ()
            self.stats["source_retries"] += 1
            self.source = self._make_source()
            if not self._open_source():
                return ()
        src = self.source
        frame = src.read_latest(timeout=timeout_s)
        if frame is None:
            if src.ended and src.live:
                self._lost(src.error or "the camera stream ended")
            elif src.ended:
                self._end(f"source ended: {src.error}" if src.error else
                          f"source ended: {src.name}, {self.next_id - self.base} frames")
            elif src.live and time.monotonic() - self.last_frame_t > self.stall_s:
                self._lost(f"no frame for {self.stall_s:g} s")
            return ()
        self.last_frame_t = time.monotonic()
        msg = frame_to_message(frame, self.depth)
        fid = frame.frame_id + self.base
        if fid != msg.frame_id:
            import dataclasses

            msg = dataclasses.replace(msg, frame_id=fid)
        self.next_id = fid + 1
        return [("video", msg)]

    def snapshot(self) -> dict[str, Any] | None:
        return {"next_frame_id": self.next_id} if self.next_id else None

    def restore(self, state: dict[str, Any]) -> None:
        self.next_id = self.base = int(state.get("next_frame_id", 0))

    @property
    def ended(self) -> bool:
        return self._done

    def counters(self) -> dict[str, int]:
        c = {**self.totals, **self.stats, "source_down": int(self.down_since is not None),
             "ended": int(self._done)}
        if self.source is not None and self.down_since is None:
            st = self.source.stats
            c["captured"] += st.captured
            c["source_dropped"] += st.dropped
            c["source_failures"] += st.failures
            c["source_limited"] += st.limited
            c["source_skipped"] += st.skipped
        return c

    def close(self) -> None:
        if self.source is not None:
            self.source.close()
