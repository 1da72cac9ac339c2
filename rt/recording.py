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

Crash safety: each record is written whole, unbuffered, as it arrives (a killed recorder loses
nothing it was given) and the file is fsync'd at least every :data:`FSYNC_S` second (and at
close), so a machine crash loses at most the last second. A full or read-only disk holds
records in memory and retries (:class:`RecordingWriter`). A reader
stops cleanly at a torn or corrupt tail (short header, short payload, bad CRC, oversize
length), reports where, and yields everything before it.

Names: a recording name is one path component of ``[A-Za-z0-9._-]`` not starting with a dot
(the rule of :class:`rt.messages.RecordStart`); :func:`recording_dir` also refuses anything
that resolves outside the root (symlinks included).
"""

from __future__ import annotations

import json
import logging
import os
import re
import struct
import time
import zlib
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from rt.messages import (
    MAX_HEIGHT,
    MAX_WIDTH,
    Message,
    MessageError,
    VideoFrame,
    decode_single,
    encode_single,
)
from rt.wire import check_bool, check_int, check_str

MAGIC = b"DBREC01\n"
HEADER = struct.Struct("<II")
#: Largest record accepted (a 4K frame as JPEG plus depth PNG fits easily).
MAX_RECORD_BYTES = 64 << 20
#: Seconds between fsyncs at most.
FSYNC_S = 1.0
#: A new segment after this many bytes (keeps files manageable; each is independent).
SEGMENT_BYTES = 512 << 20
#: Records held in memory while the disk refuses writes (~100 s of 640x480 video + boxes).
MAX_PENDING_BYTES = 256 << 20
#: Seconds between retries while the disk refuses writes.
RETRY_S = 1.0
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


log = logging.getLogger(__name__)
#: Longest stream name a record may carry (the graph's are a few characters).
MAX_STREAM_CHARS = 64
#: Skipped-record reasons a :class:`ReadReport` keeps (all are counted, the first few logged).
MAX_SKIP_REASONS = 20
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a JPEG's frame header (SOFn), read without decoding; MessageError
    when ``data`` is not a JPEG or has no frame header."""
    if data[:2] != b"\xff\xd8":
        raise MessageError("video.pixels", "not a JPEG (no start-of-image marker)")
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            raise MessageError("video.pixels", f"corrupt JPEG (no marker at byte {i})")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image / start of scan before any frame header
            break
        if marker in _JPEG_SOF and i + 9 <= len(data):
            return (int.from_bytes(data[i + 7:i + 9], "big"),
                    int.from_bytes(data[i + 5:i + 7], "big"))
        i += 2 + int.from_bytes(data[i + 2:i + 4], "big")
    raise MessageError("video.pixels", "corrupt JPEG (no frame header)")


def _png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk; MessageError when ``data`` is not a PNG."""
    if data[:8] != _PNG_MAGIC or data[12:16] != b"IHDR" or len(data) < 24:
        raise MessageError("video.depth", "not a PNG (no signature and IHDR chunk)")
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _check_image_size(field: str, size: tuple[int, int]) -> None:
    """Refuse an image header claiming more than MAX_WIDTH x MAX_HEIGHT before decoding it: a
    30000x30000 JPEG of a few hundred bytes would otherwise allocate 2.7 GB."""
    w, h = size
    if not (1 <= w <= MAX_WIDTH and 1 <= h <= MAX_HEIGHT):
        raise MessageError(field, f"image of {w}x{h} pixels; the limit is "
                           f"{MAX_WIDTH}x{MAX_HEIGHT}")


def _imdecode(field: str, data: object, flags: int) -> np.ndarray:
    import cv2

    if not isinstance(data, bytes):
        raise MessageError(field, f"expected image bytes, got {type(data).__name__}")
    _check_image_size(field, _jpeg_size(data) if field == "video.pixels" else _png_size(data))
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as e:
        raise MessageError(field, f"undecodable image ({str(e).strip().splitlines()[-1]})"
                           ) from None
    if img is None:
        raise MessageError(field, "undecodable image in the recording")
    return img


def _record_to_video(rec: object) -> VideoFrame:
    import cv2

    if not isinstance(rec, dict):
        raise MessageError("video", f"bad video record: expected a map, got {type(rec).__name__}")
    try:
        gray = check_bool("video.gray", rec["gray"])
        img = _imdecode("video.pixels", rec["jpeg"],
                        cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
        depth = None
        if rec.get("depth_png") is not None:
            depth = _imdecode("video.depth", rec["depth_png"], cv2.IMREAD_UNCHANGED)
        if img.ndim == 2:
            img = img[..., None]
        stamps = rec["stamps"]
        if not isinstance(stamps, list):
            raise MessageError("video.stamps", f"expected a list, got {type(stamps).__name__}")
        return VideoFrame(frame_id=rec["frame_id"], capture_ns=rec["capture_ns"],
                          stamps=tuple(tuple(s) if isinstance(s, list) else s for s in stamps),
                          width=img.shape[1], height=img.shape[0],
                          pixel_format="gray8" if gray else "bgr8", pixels=img,
                          depth=depth)
    except KeyError as e:
        raise MessageError("video", f"bad video record (missing {e})") from None


# ------------------------------------------------------------------ writer


class RecordingWriter:
    """Appends records to a fresh segment of recording ``root/name`` (see module docstring).

    Each record goes to the file with one unbuffered ``write`` as soon as it is encoded, so a
    killed recorder loses nothing it was given (the kernel holds the bytes) and a machine crash
    loses at most the last :data:`FSYNC_S`. When the disk refuses a write (full, read-only,
    I/O error) the torn tail is cut off (the file ends on a whole record), the record is kept
    in memory with every later one (up to :data:`MAX_PENDING_BYTES`, then the oldest video
    frames go first, counted in ``dropped``) and the writer retries every :data:`RETRY_S`;
    ``error`` says why until a retry succeeds. A folder that cannot be created or written at
    start is a :class:`RecordingError` naming it.
    """

    def __init__(self, root: str | Path, name: str, session: dict[str, Any] | None = None,
                 jpeg_quality: int = JPEG_QUALITY,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.dir = recording_dir(root, name)
        self.clock = clock  # seconds, for the fsync and retry periods
        self.jpeg_quality = jpeg_quality
        self.records = 0   # records on disk
        self.bytes = 0
        self.dropped = 0   # records given up (memory cap while the disk refused writes)
        self.error = ""    # why the disk refuses writes now ("" when fine)
        self._pending: deque[tuple[str, bytes]] = deque()  # (kind, header + payload)
        self._pending_bytes = 0
        self._fd: int | None = None
        self._dirty = False
        self._last_sync = self._last_try = clock()
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            meta = self.dir / "session.json"
            if session is not None and not meta.exists():
                tmp = meta.with_suffix(".tmp")
                tmp.write_text(json.dumps(session, indent=1))
                os.replace(tmp, meta)
            self._segment_index = max((int(p.stem.split("-")[1]) for p in self._segments()),
                                      default=0)
            self._open_segment()
        except OSError as e:
            self._close_fd()
            raise RecordingError(f"cannot record into {self.dir}: {e.strerror or e} (is the "
                                 "folder read-only or the disk full? pick another with "
                                 "--record-root)") from None

    def _segments(self) -> list[Path]:
        return sorted(self.dir.glob("segment-*.dbrec"))

    def _open_segment(self) -> None:
        self._close_fd()
        self._segment_index += 1
        self.path = self.dir / f"segment-{self._segment_index:06d}.dbrec"
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        self._segment_bytes = 0  # bytes of whole records (and the magic) in this segment
        self._write_whole(MAGIC)
        self._segment_bytes = len(MAGIC)

    def _close_fd(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.fsync(fd)
            except OSError:
                pass
            os.close(fd)

    def _write_whole(self, data: bytes) -> None:
        """Write all of ``data`` or none of it: on an error the file is cut back to its last
        whole record and the error is raised."""
        view, done = memoryview(data), 0
        try:
            while done < len(data):
                done += os.write(self._fd, view[done:])
        except OSError:
            if done:
                try:
                    os.ftruncate(self._fd, self._segment_bytes)
                except OSError:
                    pass  # a reader still stops cleanly at the torn tail
            raise
        self._dirty = True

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
        record = HEADER.pack(len(payload), zlib.crc32(payload)) + payload
        self._pending.append((kind, record))
        self._pending_bytes += len(record)
        if not self.error:
            self._drain()
        self._cap()
        self.tick()

    def _drain(self) -> None:
        """Write the held records in order; stop (and remember why) at the first refusal."""
        self._last_try = self.clock()
        try:
            while self._pending:
                kind, record = self._pending[0]
                if self._segment_bytes + len(record) > SEGMENT_BYTES:
                    self._open_segment()
                self._write_whole(record)
                self._pending.popleft()
                self._pending_bytes -= len(record)
                self._segment_bytes += len(record)
                self.records += 1
                self.bytes += len(record)
            self.error = ""
        except OSError as e:
            self.error = f"cannot write {self.path}: {e.strerror or e}"

    def _cap(self) -> None:
        """Keep the held records under :data:`MAX_PENDING_BYTES`: oldest video first."""
        while self._pending_bytes > MAX_PENDING_BYTES and self._pending:
            victim = next((i for i, (k, _) in enumerate(self._pending) if k == "jpeg"), 0)
            _, record = self._pending[victim]
            del self._pending[victim]
            self._pending_bytes -= len(record)
            self.dropped += 1

    @property
    def pending(self) -> int:
        """Records held in memory because the disk refused them."""
        return len(self._pending)

    def tick(self) -> None:
        """Retry held records every :data:`RETRY_S`; fsync when the last one is
        :data:`FSYNC_S` old (call at least that often)."""
        now = self.clock()
        if self._pending and now - self._last_try >= RETRY_S:
            self._drain()
        if self._dirty and now - self._last_sync >= FSYNC_S:
            self._sync()

    def _sync(self) -> None:
        try:
            os.fsync(self._fd)
        except OSError as e:
            self.error = self.error or f"cannot sync {self.path}: {e.strerror or e}"
        self._dirty = False
        self._last_sync = self.clock()

    def close(self) -> None:
        """Write what is held (one last try), sync and close; records the disk still refuses
        are counted in ``dropped``."""
        if self._fd is None:
            return
        if self._pending:
            self._drain()
            self.dropped += len(self._pending)
            self._pending.clear()
            self._pending_bytes = 0
        self._close_fd()


# ------------------------------------------------------------------ reader


@dataclass
class Record:
    stream: str
    recv_ns: int
    message: Message


@dataclass
class ReadReport:
    """What a read found: records read, bad records skipped (with the first reasons, each
    also logged), and a torn tail if any."""

    records: int = 0
    skipped: int = 0
    torn: list[str] | None = None
    skip_reasons: list[str] = field(default_factory=list)  # the first MAX_SKIP_REASONS

    def note_torn(self, path: Path, offset: int, why: str) -> None:
        self.torn = [*(self.torn or []), f"{path.name} at byte {offset}: {why}"]

    def note_skipped(self, path: Path, offset: int, why: str) -> None:
        self.skipped += 1
        text = f"{path.name} at byte {offset}: {why}"
        if len(self.skip_reasons) < MAX_SKIP_REASONS:
            self.skip_reasons.append(text)
        if self.skipped <= 5 or self.skipped % 100 == 0:  # a bad file must not flood logs
            log.warning("recording: skipped record #%d (%s)", self.skipped, text)


def read_segment(path: str | Path, report: ReadReport | None = None) -> Iterator[Record]:
    """Records of one segment in order; stops cleanly at a torn or corrupt tail; skips (and
    counts, and logs) a checksummed record whose content is invalid."""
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
                report.note_torn(path, offset, f"record length {size} over the limit "
                                 f"({MAX_RECORD_BYTES} bytes)")
                return
            payload = f.read(size)
            if len(payload) < size:
                report.note_torn(path, offset, f"short payload ({len(payload)} of {size})")
                return
            if zlib.crc32(payload) != crc:
                report.note_torn(path, offset, "CRC mismatch")
                return
            try:
                rec = _parse(payload)
            except MessageError as e:
                report.note_skipped(path, offset, str(e))
                rec = None
            offset += HEADER.size + size
            if rec is not None:
                report.records += 1
                yield rec


def _parse(payload: bytes) -> Record:
    """A checksummed payload -> Record; MessageError naming what is invalid."""
    try:
        items = msgpack.unpackb(payload, raw=False, max_ext_len=0)
    except (ValueError, TypeError, msgpack.UnpackException) as e:
        raise MessageError("record", f"malformed msgpack ({type(e).__name__}: {e})") from None
    if not isinstance(items, list) or len(items) != 4:
        raise MessageError("record", "expected [stream, kind, recv_ns, data]")
    stream, kind, recv, data = items
    stream = check_str("record.stream", stream, MAX_STREAM_CHARS, min_chars=1)
    recv = check_int("record.recv_ns", recv, 0, 2**63 - 1)
    if kind == "jpeg":
        msg = _record_to_video(data)
    elif kind == "msg":
        if not isinstance(data, bytes):
            raise MessageError("record.data", f"expected bytes, got {type(data).__name__}")
        msg = decode_single(data)
    else:
        raise MessageError("record.kind", f"expected 'msg' or 'jpeg', got {str(kind)[:40]!r}")
    return Record(stream, recv, msg)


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
