"""Session recordings: an append-only, crash-safe log of messages in segment files.

Layout: ``<root>/<name>/`` holds ``session.json`` (what the session was: source, camera,
part names; written once at start) and segment files ``segment-000001.dbrec``, ... (a new
segment per writer, so a restarted recorder never rewrites old bytes).

Segment file: the 8-byte magic :data:`MAGIC`, then records, each::

    u32 little-endian payload length | u32 little-endian CRC-32 of the payload | payload

The payload is a msgpack array ``[stream, kind, recv_ns, data]``: kind ``"msg"`` = ``data`` is
an :func:`rt.messages.encode_single` message (boxes, skeleton, tracks, masks, control);
kind ``"jpeg"`` = a video frame: ``data`` is a map of the VideoFrame's fields with the pixels
as JPEG bytes and the depth (if any) as 16-bit PNG bytes. No pickle.

Crash safety: records are written whole and the file is fsync'd at least every
:data:`FSYNC_S` second (and at close), so a crash loses at most the last second. A reader
stops cleanly at a torn or corrupt tail (short header, short payload, bad CRC, oversize
length), reports where, and yields everything before it.

Names: a recording name is one path component of ``[A-Za-z0-9._-]`` not starting with a dot
(the rule of :class:`rt.messages.RecordStart`); :func:`recording_dir` also refuses anything
that resolves outside the root (symlinks included).
"""

from __future__ import annotations

import json
import os
import re
import struct
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from rt.messages import Message, MessageError, VideoFrame, decode_single, encode_single

MAGIC = b"DBREC01\n"
HEADER = struct.Struct("<II")
#: Largest record accepted (a 4K frame as JPEG plus depth PNG fits easily).
MAX_RECORD_BYTES = 64 << 20
#: Seconds between fsyncs at most.
FSYNC_S = 1.0
#: A new segment after this many bytes (keeps files manageable; each is independent).
SEGMENT_BYTES = 512 << 20
JPEG_QUALITY = 90  # visually lossless for replay; ~40 KB per 640x480 frame
_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}")


class RecordingError(ValueError):
    """A bad recording name or an unreadable recording; the message says which and why."""


def recording_dir(root: str | Path, name: str) -> Path:
    """``root/name``, refusing names that are not one safe component or that escape root."""
    if not isinstance(name, str) or not _NAME.fullmatch(name) or name in (".", ".."):
        raise RecordingError(f"recording name {name!r}: use 1-128 of [A-Za-z0-9._-], not "
                             "starting with '.'")
    base = Path(root).resolve()
    path = (base / name).resolve()
    if path.parent != base:
        raise RecordingError(f"recording name {name!r} resolves outside {base}")
    return path


# ------------------------------------------------------------------ video frames as JPEG


def _video_to_record(msg: VideoFrame, quality: int) -> dict[str, Any]:
    import cv2

    img = msg.pixels
    if msg.pixel_format == "rgb8":
        img = img[..., ::-1]
    ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(img),
                           [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RecordingError(f"frame {msg.frame_id}: JPEG encoding failed")
    rec: dict[str, Any] = {"frame_id": msg.frame_id, "capture_ns": msg.capture_ns,
                           "stamps": [list(s) for s in msg.stamps],
                           "gray": msg.pixel_format == "gray8", "jpeg": jpg.tobytes(),
                           "depth_png": None}
    if msg.depth is not None:
        ok, png = cv2.imencode(".png", msg.depth)
        rec["depth_png"] = png.tobytes() if ok else None
    return rec


def _record_to_video(rec: dict[str, Any]) -> VideoFrame:
    import cv2

    try:
        buf = np.frombuffer(rec["jpeg"], np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE if rec["gray"] else cv2.IMREAD_COLOR)
        if img is None:
            raise MessageError("video.pixels", "undecodable JPEG in the recording")
        depth = None
        if rec.get("depth_png") is not None:
            depth = cv2.imdecode(np.frombuffer(rec["depth_png"], np.uint8), cv2.IMREAD_UNCHANGED)
        if img.ndim == 2:
            img = img[..., None]
        return VideoFrame(frame_id=rec["frame_id"], capture_ns=rec["capture_ns"],
                          stamps=tuple(tuple(s) for s in rec["stamps"]),
                          width=img.shape[1], height=img.shape[0],
                          pixel_format="gray8" if rec["gray"] else "bgr8", pixels=img,
                          depth=depth)
    except (KeyError, TypeError) as e:
        raise MessageError("video", f"bad video record ({type(e).__name__}: {e})") from None


# ------------------------------------------------------------------ writer


class RecordingWriter:
    """Appends records to a fresh segment of recording ``root/name`` (see module docstring)."""

    def __init__(self, root: str | Path, name: str, session: dict[str, Any] | None = None,
                 jpeg_quality: int = JPEG_QUALITY) -> None:
        self.dir = recording_dir(root, name)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.jpeg_quality = jpeg_quality
        meta = self.dir / "session.json"
        if session is not None and not meta.exists():
            tmp = meta.with_suffix(".tmp")
            tmp.write_text(json.dumps(session, indent=1))
            os.replace(tmp, meta)
        self.records = 0
        self.bytes = 0
        self._file = None
        self._segment_index = max((int(p.stem.split("-")[1]) for p in self._segments()),
                                  default=0)
        self._open_segment()
        self._last_sync = time.monotonic()

    def _segments(self) -> list[Path]:
        return sorted(self.dir.glob("segment-*.dbrec"))

    def _open_segment(self) -> None:
        if self._file is not None:
            self._sync()
            self._file.close()
        self._segment_index += 1
        self.path = self.dir / f"segment-{self._segment_index:06d}.dbrec"
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        self._file = os.fdopen(fd, "ab", buffering=1 << 20)
        self._file.write(MAGIC)
        self._segment_bytes = len(MAGIC)

    def write(self, stream: str, msg: Message, recv_ns: int | None = None) -> None:
        """Append one message (video frames go as JPEG)."""
        recv = time.monotonic_ns() if recv_ns is None else recv_ns
        if isinstance(msg, VideoFrame):
            kind, data = "jpeg", _video_to_record(msg, self.jpeg_quality)
        else:
            kind, data = "msg", encode_single(msg)
        payload = msgpack.packb([stream, kind, recv, data], use_bin_type=True)
        if len(payload) > MAX_RECORD_BYTES:
            raise RecordingError(f"{stream} record of {len(payload)} bytes is over the limit")
        if self._segment_bytes + len(payload) > SEGMENT_BYTES:
            self._open_segment()
        self._file.write(HEADER.pack(len(payload), zlib.crc32(payload)) + payload)
        self._segment_bytes += HEADER.size + len(payload)
        self.records += 1
        self.bytes += HEADER.size + len(payload)
        self.tick()

    def tick(self) -> None:
        """fsync when the last one is :data:`FSYNC_S` old (call at least that often)."""
        if time.monotonic() - self._last_sync >= FSYNC_S:
            self._sync()

    def _sync(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())
        self._last_sync = time.monotonic()

    def close(self) -> None:
        if self._file is not None:
            self._sync()
            self._file.close()
            self._file = None


# ------------------------------------------------------------------ reader


@dataclass
class Record:
    stream: str
    recv_ns: int
    message: Message


@dataclass
class ReadReport:
    """What a read found: records read, bad records skipped, and a torn tail if any."""

    records: int = 0
    skipped: int = 0
    torn: list[str] | None = None

    def note_torn(self, path: Path, offset: int, why: str) -> None:
        self.torn = [*(self.torn or []), f"{path.name} at byte {offset}: {why}"]


def read_segment(path: str | Path, report: ReadReport | None = None) -> Iterator[Record]:
    """Records of one segment in order; stops cleanly at a torn or corrupt tail."""
    path = Path(path)
    report = report if report is not None else ReadReport()
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path}: not a dancingbox segment (bad magic)")
        offset = len(MAGIC)
        while True:
            head = f.read(HEADER.size)
            if not head:
                return
            if len(head) < HEADER.size:
                report.note_torn(path, offset, "short record header")
                return
            size, crc = HEADER.unpack(head)
            if size > MAX_RECORD_BYTES:
                report.note_torn(path, offset, f"record length {size} over the limit")
                return
            payload = f.read(size)
            if len(payload) < size:
                report.note_torn(path, offset, f"short payload ({len(payload)} of {size})")
                return
            if zlib.crc32(payload) != crc:
                report.note_torn(path, offset, "CRC mismatch")
                return
            offset += HEADER.size + size
            rec = _parse(payload)
            if rec is None:
                report.skipped += 1
                continue
            report.records += 1
            yield rec


def _parse(payload: bytes) -> Record | None:
    """A checksummed payload -> Record; None (skipped) when its content is invalid."""
    try:
        stream, kind, recv, data = msgpack.unpackb(payload, raw=False, max_ext_len=0)
        if kind == "jpeg":
            msg = _record_to_video(data)
        elif kind == "msg":
            msg = decode_single(data)
        else:
            return None
        return Record(str(stream), int(recv), msg)
    except (MessageError, ValueError, TypeError, msgpack.UnpackException):
        return None


def read_recording(path: str | Path, report: ReadReport | None = None) -> Iterator[Record]:
    """Every record of recording folder ``path`` (all segments, in order)."""
    path = Path(path)
    segments = sorted(path.glob("segment-*.dbrec"))
    if not segments:
        raise RecordingError(f"{path}: no segment-*.dbrec files (not a recording?)")
    for seg in segments:
        yield from read_segment(seg, report)


def read_session(path: str | Path) -> dict[str, Any]:
    """The recording's ``session.json`` (empty when absent or unreadable)."""
    try:
        data = json.loads((Path(path) / "session.json").read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def is_recording(path: str | Path) -> bool:
    p = Path(path)
    return p.is_dir() and any(p.glob("segment-*.dbrec"))
