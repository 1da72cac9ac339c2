"""The web page's wire schema (version :data:`WEB_SCHEMA_VERSION`): JSON both ways, JPEG frames.

Server -> page, on ``GET /ws?token=T`` (text messages are JSON objects with ``"type"``):

* ``hello``: ``{"v", "parts": [name], "colors": ["#rrggbb"], "joints": [name],
  "parents": [int], "box_edges": [[i, j] x 12], "source", "camera": bool,
  "recording": name | null, "takes": [name]}``
  once, first;
* a binary message per video frame: ``uint32 LE n`` + ``n`` bytes of JSON header
  ``{"type": "frame", "frame_id", "width", "height", "overlay": bool}`` + the JPEG (masks,
  tracks and projected boxes already drawn when ``overlay``);
* ``boxes``: ``{"frame_id", "corners": [[[x, y, z] x 8] x K] (world metres, +Y up),
  "part_ids", "valid", "confidence"}`` at 20 fps;
* ``skeleton``: ``{"frame_id", "positions": [[x, y, z] x 22] (world metres), "root",
  "contacts", "latency_ms"}`` (glass-to-server);
* ``stats``: ``{"fps": {stream: f}, "latency_ms": {stream: {"p50", "p95"}}, "stages_ms",
  "warnings": [text], "frames_skipped", "skeleton_frames", "rejected", "failures",
  "recording"}`` twice a second;
* ``reply``: ``{"id", "ok", "control_ids" | "error"}``, the answer to a control message
  sent over the WebSocket.

Page -> server: control requests, as the body of ``POST /api/control`` (header
``X-Dancingbox-Token: T``) or as a WebSocket text message (with an optional ``"id"`` echoed
in the reply):

* ``{"type": "prompt", "frame_id": N, "points": [{"part": 0..7 | "ground", "x", "y",
  "positive": true}]}``: clicks on frame N in its pixels (re-prompting re-seeds the named
  parts; the others carry on);
* ``{"type": "text", "text": "..."}``; ``{"type": "reset"}``; ``{"type": "keyframe",
  "label": ""}``; ``{"type": "record", "action": "start" | "stop", "name": "take1"}``.

Every request is validated here; a bad one raises :class:`RequestError` whose text says what
was wrong, and nothing is sent to the graph.
"""

from __future__ import annotations

import json
import math
import struct
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rt.messages import (
    GROUND_PART,
    MAX_PART_ID,
    BoxFrame,
    Click,
    ControlMessage,
    Keyframe,
    MessageError,
    RecordStart,
    RecordStop,
    Reset,
    SkeletonFrame,
    TextPrompt,
)

WEB_SCHEMA_VERSION = 1
TOKEN_HEADER = "X-Dancingbox-Token"
#: Largest request body / WebSocket message the server reads (a prompt of 64 points is ~4 KiB).
MAX_REQUEST_BYTES = 64 * 1024
#: Most points in one prompt (8 parts x 8 points).
MAX_POINTS = 64
CONTROL_TYPES = ("prompt", "text", "reset", "keyframe", "record")


class RequestError(ValueError):
    """A control request the server refuses; the text is shown to the user."""


def parse_json(data: str | bytes) -> dict[str, Any]:
    """Request text -> a JSON object; RequestError when it is not one (over
    :data:`MAX_REQUEST_BYTES` bytes, not JSON, nested deeper than the parser's recursion limit,
    or not an object)."""
    size = len(data) if isinstance(data, bytes | bytearray) else len(data.encode("utf-8",
                                                                               "surrogatepass"))
    if size > MAX_REQUEST_BYTES:
        raise RequestError(f"request is {size} bytes; the limit is {MAX_REQUEST_BYTES}")
    try:
        body = json.loads(data)
    except (ValueError, UnicodeDecodeError) as e:
        raise RequestError(f"bad JSON: {e}") from None
    except RecursionError:  # "[[[[..." within the byte limit: the C parser gives up
        raise RequestError("bad JSON: nested too deeply") from None
    if not isinstance(body, dict):
        raise RequestError(f"expected a JSON object, got {type(body).__name__}")
    return body


def _short(value: object, limit: int = 60) -> str:
    """repr for error texts, cut to ``limit`` characters (a request may be 64 KiB)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _number(point: dict[str, Any], key: str, i: int) -> float:
    v = point.get(key)
    try:  # JSON integers are unbounded: 1e400 written out overflows float
        x = float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        raise RequestError(f"points[{i}].{key}: expected a finite number, got {_short(v)}")
    return x


def _part(value: object, i: int) -> int:
    if value == "ground":
        return GROUND_PART
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_PART_ID:
        raise RequestError(f"points[{i}].part: expected 0..{MAX_PART_ID} or 'ground', "
                           f"got {_short(value)}")
    return value


def _prompt(body: dict[str, Any],
            frame_size: Callable[[int], tuple[int, int] | None]) -> list[ControlMessage]:
    fid = body.get("frame_id")
    if isinstance(fid, bool) or not isinstance(fid, int) or fid < 0:
        raise RequestError(f"frame_id: expected the clicked frame's id (int >= 0), "
                           f"got {_short(fid)}")
    points = body.get("points")
    if not isinstance(points, list) or not points:
        raise RequestError("points: expected a non-empty list of {part, x, y}")
    if len(points) > MAX_POINTS:
        raise RequestError(f"points: {len(points)} points; at most {MAX_POINTS}")
    size = frame_size(fid)
    if size is None:
        raise RequestError("no video frame seen yet: wait for the picture, then click")
    w, h = size
    out: list[ControlMessage] = []
    for i, p in enumerate(points):
        if not isinstance(p, dict):
            raise RequestError(f"points[{i}]: expected an object {{part, x, y}}")
        x, y = _number(p, "x", i), _number(p, "y", i)
        if not (0 <= x < w and 0 <= y < h):
            raise RequestError(f"points[{i}]: ({x:g}, {y:g}) is outside the {w}x{h} frame")
        positive = p.get("positive", True)
        if not isinstance(positive, bool):
            raise RequestError(f"points[{i}].positive: expected true or false")
        out.append(Click(control_id=0, x=x, y=y, part=_part(p.get("part"), i), frame_id=fid,
                         positive=positive))
    if all(c.part == GROUND_PART for c in out):
        raise RequestError("points: only ground-board clicks; click at least one part too "
                           "(the ground is placed together with the parts)")
    return out


def parse_control(body: dict[str, Any],
                  frame_size: Callable[[int], tuple[int, int] | None]) -> list[ControlMessage]:
    """A control request (module docstring) -> the control messages to send, in order.

    frame_size(frame_id) -> (width, height) of that frame (or of the newest one), None when no
    frame has been seen."""
    kind = body.get("type")
    try:
        if kind == "prompt":
            return _prompt(body, frame_size)
        if kind == "text":
            text = body.get("text", "")
            if not isinstance(text, str):
                raise RequestError("text: expected a string")
            return [TextPrompt(control_id=0, text=text.strip())]
        if kind == "reset":
            return [Reset(control_id=0)]
        if kind == "keyframe":
            label = body.get("label", "")
            if not isinstance(label, str):
                raise RequestError("label: expected a string")
            return [Keyframe(control_id=0, label=label)]
        if kind == "record":
            action = body.get("action")
            if action == "stop":
                return [RecordStop(control_id=0)]
            if action != "start":
                raise RequestError(f"action: expected 'start' or 'stop', got {_short(action)}")
            name = body.get("name") or time.strftime("web-%Y%m%d-%H%M%S")
            if not isinstance(name, str):
                raise RequestError("name: expected a string")
            return [RecordStart(control_id=0, name=name)]
    except MessageError as e:
        raise RequestError(str(e)) from None
    raise RequestError(f"type: expected one of {', '.join(CONTROL_TYPES)}, "
                       f"got {_short(kind)}")


# ------------------------------------------------------------------ server -> page


def pack_frame(header: dict[str, Any], jpeg: bytes) -> bytes:
    """One binary WebSocket message: uint32 LE header length, JSON header, JPEG bytes."""
    head = json.dumps({"type": "frame", **header}, separators=(",", ":")).encode()
    return struct.pack("<I", len(head)) + head + jpeg


def unpack_frame(data: bytes) -> tuple[dict[str, Any], bytes]:
    """Inverse of :func:`pack_frame` (for tests and Python clients)."""
    (n,) = struct.unpack_from("<I", data)
    return json.loads(data[4:4 + n]), data[4 + n:]


def _r(a: np.ndarray, nd: int = 4) -> list:
    return np.round(np.asarray(a, np.float64), nd).tolist()


def boxes_json(msg: BoxFrame) -> dict[str, Any]:
    return {"type": "boxes", "frame_id": msg.frame_id, "corners": _r(msg.corners),
            "part_ids": msg.part_ids.tolist(), "valid": msg.valid.tolist(),
            "confidence": _r(msg.confidence, 3)}


def skeleton_json(msg: SkeletonFrame, latency_ms: float) -> dict[str, Any]:
    return {"type": "skeleton", "frame_id": msg.frame_id, "positions": _r(msg.positions),
            "root": _r(msg.root_translation), "contacts": msg.foot_contacts.tolist(),
            "latency_ms": round(latency_ms, 2)}
