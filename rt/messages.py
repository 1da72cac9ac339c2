"""Every message type that travels between dancingbox stages, and its wire codec.

Stages are OS processes connected by ZeroMQ.  Messages are immutable frozen
dataclasses; numpy arrays inside them are read-only.  Construction validates
(raising :class:`MessageError`), and decoding constructs, so the encoder and the
decoder share one validator.  No pickle: part 0 of every message is a msgpack
map, bulky pixel buffers travel as extra zero-copy ZeroMQ parts.

Streams
-------
======================  ==========  ==========================================
class                   tag         content
======================  ==========  ==========================================
:class:`VideoFrame`     video       camera image (+ optional depth), 2-3 parts
:class:`PartMasks`      masks       per-pixel part labels, zlib inline
:class:`PointTracks`    tracks      2D tracked points with part ids
:class:`BoxFrame`       boxes       up to 8 oriented 3D part boxes
:class:`SkeletonFrame`  skeleton    22-joint human pose from the motion model
:class:`Click`          click       UI: point on a part or the ground board
:class:`TextPrompt`     text        UI: text conditioning for the motion model
:class:`Reset`          reset       UI: reset tracking / generation state
:class:`Keyframe`       keyframe    UI: mark the current moment
:class:`RecordStart`    rec_start   UI: start recording into a named folder
:class:`RecordStop`     rec_stop    UI: stop recording
======================  ==========  ==========================================

Data messages (:class:`DataMessage`) carry ``frame_id`` (uint64 capture frame
counter) and ``capture_ns``, the ``time.monotonic_ns()`` reading taken when the
frame was captured; both are copied unchanged through every stage and never
re-stamped on receipt.  Each stage appends ``(stage name, monotonic ns)`` to
``stamps`` with :meth:`DataMessage.with_stamp`, so end-to-end and per-stage
latency is ``stamp - capture_ns``.  All stages run on one host, so monotonic
clocks are comparable.  Control messages (:class:`ControlMessage`) carry a
``control_id`` and their own ``sent_ns``.

World frame: right-handed, metres, +Y up, origin on the ground board; the
character faces +Z and its left is +X.  Quaternions are (w, x, y, z), unit
norm.  Skeleton joints are in HumanML3D order, see :data:`JOINT_NAMES`.

Wire format: part 0 is a msgpack map ``{"v": SCHEMA_VERSION, "t": tag, ...}``.
Small arrays are inline msgpack bin, little-endian, dtype and trailing shape
fixed by this schema (never read from the wire).  A bulky buffer field holds
either inline bin or the index of the extra part that carries it (``nil`` when
absent).  :func:`encode_single` inlines everything into one part, for CONFLATE
sockets.  Versioning: any change to the wire layout bumps
:data:`SCHEMA_VERSION`; decoders reject every other version with a
:class:`MessageError` naming both versions, so mixed deployments fail loudly.
"""

import dataclasses
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self, TypeVar

import numpy as np

from models.skeleton import FOOT_JOINTS, JOINT_NAMES, NUM_JOINTS
from rt.wire import (
    Dim,
    MessageError,
    array_buffer,
    array_bytes,
    array_from_buffer,
    as_buffer,
    check_array,
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_str,
    deflate,
    inflate_exact,
    pack,
    unpack,
)

__all__ = [
    "FOOT_CONTACT_JOINTS",
    "GROUND_PART",
    "JOINT_NAMES",
    "MAX_BOXES",
    "MAX_HEADER_BYTES",
    "MAX_HEIGHT",
    "MAX_PART_ID",
    "MAX_SINGLE_BYTES",
    "MAX_TEXT_CHARS",
    "MAX_TRACKS",
    "MAX_WIDTH",
    "MESSAGE_TYPES",
    "NUM_JOINTS",
    "PIXEL_FORMATS",
    "QUAT_NORM_TOL",
    "SCHEMA_VERSION",
    "BoxFrame",
    "Click",
    "ControlMessage",
    "DataMessage",
    "Keyframe",
    "Message",
    "MessageError",
    "PartMasks",
    "PointTracks",
    "RecordStart",
    "RecordStop",
    "Reset",
    "SkeletonFrame",
    "TextPrompt",
    "VideoFrame",
    "decode",
    "decode_single",
    "encode",
    "encode_single",
    "register",
]

SCHEMA_VERSION = 1

# --- size limits: each bounds what a malformed or hostile peer can make a
# decoder allocate, and documents what the pipeline is built for.
MAX_WIDTH = 4096  # largest camera image accepted (4K); caps a bgr8 frame at 48 MiB
MAX_HEIGHT = 4096
MAX_HEADER_BYTES = 4 << 20  # part 0 is parsed before validation; zlib masks fit
MAX_TRACKS = 4096  # point-tracker budget; keeps a tracks header near 40 KiB
MAX_BOXES = 8  # tracked parts per object: part ids 0..7, mask labels 1..8
MAX_TEXT_CHARS = 1000  # prompt for the text encoder, far beyond its token window
MAX_LABEL_CHARS = 64  # keyframe label shown in the UI
MAX_RECORD_NAME_CHARS = 128  # recording folder name
MAX_STAGE_CHARS = 64  # stage name in a stamp
MAX_STAMPS = 32  # one stamp per stage; a longer list means a forwarding loop
MAX_PARTS = 3  # header + pixels + depth
# One CONFLATE part may inline a full-size bgr8 frame and its uint16 depth.
MAX_SINGLE_BYTES = MAX_HEADER_BYTES + MAX_WIDTH * MAX_HEIGHT * (3 + 2)
# Coarse msgpack-level caps; the per-field validators give precise, named errors.
_MAX_STR_BYTES = 64 << 10
_MAX_ARRAY_LEN = 1024
_MAX_MAP_LEN = 64

_MAX_U64 = 2**64 - 1
_MAX_NS = 2**63 - 1  # monotonic ns fit int64
MAX_PART_ID = MAX_BOXES - 1
GROUND_PART = -1  # Click.part for the ground board rather than an object part

PIXEL_FORMATS: dict[str, int] = {"bgr8": 3, "rgb8": 3, "gray8": 1}  # -> channels

# The skeleton is the project's one canonical skeleton (models/skeleton.py, torch-free).
FOOT_CONTACT_JOINTS: tuple[str, ...] = tuple(JOINT_NAMES[j] for j in FOOT_JOINTS)
QUAT_NORM_TOL = 1e-3

_RECORD_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]*")

_ArraySpec = tuple[type[np.generic], tuple[int, ...]]


class _Reader:
    """Hands out header fields and extra parts; anything left over is an error."""

    def __init__(self, tag: str, header: dict[str, object], parts: list[memoryview]):
        self.tag = tag
        self.header = header
        self.parts = parts
        self.next_part = 1

    def take(self, name: str) -> object:
        if name not in self.header:
            raise MessageError(f"{self.tag}.{name}", "missing field")
        return self.header.pop(name)

    def blob(self, name: str) -> bytes | memoryview | None:
        value = self.take(name)
        if value is None or isinstance(value, bytes):
            return value
        if type(value) is not int or value != self.next_part:
            raise MessageError(
                f"{self.tag}.{name}",
                f"expected binary data, nil or part index {self.next_part}, "
                f"got {type(value).__name__}",
            )
        self.next_part += 1
        if value >= len(self.parts):
            raise MessageError(
                "parts",
                f"{self.tag}.{name} is in part {value}, but got only {len(self.parts)} parts",
            )
        return self.parts[value]

    def finish(self) -> None:
        if self.header:
            raise MessageError(f"{self.tag}.{min(self.header)}", "unexpected field")
        if len(self.parts) != self.next_part:
            raise MessageError(
                "parts",
                f"expected {self.next_part} parts for {self.tag!r}, got {len(self.parts)}",
            )


class _Message:
    """Machinery shared by both families (not a message type itself)."""

    __slots__ = ()
    TAG: ClassVar[str] = ""  # wire type tag; set by every concrete message
    _COMMON: ClassVar[tuple[str, ...]] = ()  # family fields, passed through
    _SCALARS: ClassVar[tuple[str, ...]] = ()  # msgpack-native fields
    _ARRAYS: ClassVar[dict[str, _ArraySpec]] = {}  # small inline arrays
    _BLOBS: ClassVar[tuple[str, ...]] = ()  # big buffers: inline or extra part

    @classmethod
    def _f(cls, name: str) -> str:
        return f"{cls.TAG or cls.__name__}.{name}"

    def _set(self, name: str, value: object) -> None:
        object.__setattr__(self, name, value)  # frozen: only __post_init__ may

    def _scalar(self, name: str, check: Callable[..., Any], *args: Any, **kw: Any) -> Any:
        """Validate field ``name`` with ``check(field, value, ...)``; store the result."""
        value = check(self._f(name), getattr(self, name), *args, **kw)
        self._set(name, value)
        return value

    def _array(self, name: str, dtype: type[np.generic], shape: tuple[Dim, ...], **kw: Any) -> Any:
        """Validate array field ``name`` (see :func:`check_array`); store the frozen view."""
        return self._scalar(name, check_array, dtype, shape, **kw)

    def _validate_common(self) -> None:
        raise NotImplementedError

    def _check(self) -> None:
        """Validate and normalise this type's own fields (subclass hook)."""

    def __post_init__(self) -> None:
        if MESSAGE_TYPES.get(type(self).TAG) is not type(self):
            raise TypeError(f"{type(self).__name__} is not a registered message type")
        self._validate_common()
        self._check()

    def _wire_fields(self) -> dict[str, object]:
        out = {name: getattr(self, name) for name in self._COMMON + self._SCALARS}
        out.update({name: array_bytes(getattr(self, name)) for name in self._ARRAYS})
        return out

    @classmethod
    def _from_wire(cls, reader: _Reader) -> dict[str, Any]:
        kwargs = {name: reader.take(name) for name in cls._COMMON + cls._SCALARS}
        for name, (dtype, shape) in cls._ARRAYS.items():
            kwargs[name] = array_from_buffer(cls._f(name), reader.take(name), dtype, shape)
        return kwargs


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class DataMessage(_Message):
    """Base of per-frame data messages; equality compares arrays by value."""

    _COMMON: ClassVar[tuple[str, ...]] = ("frame_id", "capture_ns", "stamps")
    frame_id: int
    capture_ns: int
    stamps: tuple[tuple[str, int], ...] = ()

    def _validate_common(self) -> None:
        self._scalar("frame_id", check_int, 0, _MAX_U64)
        self._scalar("capture_ns", check_int, 0, _MAX_NS)
        stamps = self.stamps
        if not isinstance(stamps, tuple | list):
            raise MessageError(
                self._f("stamps"), f"expected a tuple of (stage, ns), got {type(stamps).__name__}"
            )
        if len(stamps) > MAX_STAMPS:
            raise MessageError(
                self._f("stamps"), f"has {len(stamps)} stamps; the limit is {MAX_STAMPS}"
            )
        out: list[tuple[str, int]] = []
        for i, stamp in enumerate(stamps):
            name = self._f(f"stamps[{i}]")
            if not isinstance(stamp, tuple | list) or len(stamp) != 2:
                raise MessageError(name, "expected a (stage, ns) pair")
            stage = check_str(name, stamp[0], MAX_STAGE_CHARS, min_chars=1)
            out.append((stage, check_int(name, stamp[1], 0, _MAX_NS)))
        self._set("stamps", tuple(out))

    def with_stamp(self, stage: str, ns: int | None = None) -> Self:
        """Copy with ``(stage, ns)`` appended; ``ns`` defaults to now."""
        when = time.monotonic_ns() if ns is None else ns
        return dataclasses.replace(self, stamps=(*self.stamps, (stage, when)))

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if not (
                    isinstance(a, np.ndarray)
                    and isinstance(b, np.ndarray)
                    and a.dtype == b.dtype
                    and np.array_equal(a, b)
                ):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # arrays are not hashable


@dataclass(frozen=True, slots=True, kw_only=True)
class ControlMessage(_Message):
    """Base of UI -> pipeline control messages (hashable)."""

    _COMMON: ClassVar[tuple[str, ...]] = ("control_id", "sent_ns")
    control_id: int
    sent_ns: int = field(default_factory=time.monotonic_ns)

    def _validate_common(self) -> None:
        self._scalar("control_id", check_int, 0, _MAX_U64)
        self._scalar("sent_ns", check_int, 0, _MAX_NS)


Message = DataMessage | ControlMessage
MESSAGE_TYPES: dict[str, type[DataMessage] | type[ControlMessage]] = {}
_M = TypeVar("_M", bound=type[DataMessage] | type[ControlMessage])


def register(cls: _M) -> _M:
    """Class decorator (outermost, above ``@dataclass``): add a message type."""
    tag = cls.TAG
    if not tag or tag in MESSAGE_TYPES:
        raise ValueError(f"{cls.__name__}: type tag {tag!r} is empty or taken")
    if {"v", "t"} & {f.name for f in dataclasses.fields(cls)}:
        raise ValueError(f"{cls.__name__}: 'v' and 't' are reserved header keys")
    MESSAGE_TYPES[tag] = cls
    return cls


# ----------------------------------------------------------------- data types


@register
@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class VideoFrame(DataMessage):
    """A camera image; pixels (and depth) go as separate zero-copy parts."""

    TAG: ClassVar[str] = "video"
    _SCALARS: ClassVar[tuple[str, ...]] = ("width", "height", "pixel_format")
    _BLOBS: ClassVar[tuple[str, ...]] = ("pixels", "depth")
    width: int
    height: int
    pixel_format: str  # "bgr8" | "rgb8" | "gray8"
    pixels: np.ndarray  # uint8 (H, W, C), C = PIXEL_FORMATS[pixel_format]
    depth: np.ndarray | None = None  # uint16 (H, W) millimetres, 0 = unknown

    def _check(self) -> None:
        dims = {
            "H": self._scalar("height", check_int, 1, MAX_HEIGHT),
            "W": self._scalar("width", check_int, 1, MAX_WIDTH),
        }
        channels = PIXEL_FORMATS[self._scalar("pixel_format", check_choice, PIXEL_FORMATS)]
        self._array("pixels", np.uint8, ("H", "W", channels), dims=dims)
        if self.depth is not None:
            self._array("depth", np.uint16, ("H", "W"), dims=dims)

    @classmethod
    def _from_wire(cls, reader: _Reader) -> dict[str, Any]:
        kwargs = super(VideoFrame, cls)._from_wire(reader)
        w = check_int(cls._f("width"), kwargs["width"], 1, MAX_WIDTH)
        h = check_int(cls._f("height"), kwargs["height"], 1, MAX_HEIGHT)
        fmt = check_choice(cls._f("pixel_format"), kwargs["pixel_format"], PIXEL_FORMATS)
        kwargs["pixels"] = array_from_buffer(
            cls._f("pixels"), reader.blob("pixels"), np.uint8, (h, w, PIXEL_FORMATS[fmt])
        )
        depth = reader.blob("depth")
        if depth is not None:
            depth = array_from_buffer(cls._f("depth"), depth, np.uint16, (h, w))
        kwargs["depth"] = depth
        return kwargs


@register
@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class PartMasks(DataMessage):
    """Per-pixel part labels: 0 = background, k = part k-1 (k in 1..8)."""

    TAG: ClassVar[str] = "masks"
    labels: np.ndarray  # uint8 (H, W); zlib-compressed on the wire

    def _check(self) -> None:
        limits = {"H": MAX_HEIGHT, "W": MAX_WIDTH}
        labels = self._array("labels", np.uint8, ("H", "W"), max_dims=limits, lo=0, hi=MAX_BOXES)
        if labels.size == 0:
            raise MessageError(self._f("labels"), f"empty mask, shape {labels.shape}")

    def _wire_fields(self) -> dict[str, object]:
        h, w = self.labels.shape
        out = super(PartMasks, self)._wire_fields()
        out.update(height=h, width=w, labels=deflate(array_buffer(self.labels)))
        return out

    @classmethod
    def _from_wire(cls, reader: _Reader) -> dict[str, Any]:
        kwargs = super(PartMasks, cls)._from_wire(reader)
        h = check_int(cls._f("height"), reader.take("height"), 1, MAX_HEIGHT)
        w = check_int(cls._f("width"), reader.take("width"), 1, MAX_WIDTH)
        raw = inflate_exact(cls._f("labels"), reader.take("labels"), h * w)
        kwargs["labels"] = array_from_buffer(cls._f("labels"), raw, np.uint8, (h, w))
        return kwargs


@register
@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class PointTracks(DataMessage):
    """Tracked 2D points, N <= MAX_TRACKS."""

    TAG: ClassVar[str] = "tracks"
    _ARRAYS: ClassVar[dict[str, _ArraySpec]] = {
        "points": (np.float32, (-1, 2)),
        "part_ids": (np.uint8, (-1,)),
        "visible": (np.bool_, (-1,)),
    }
    points: np.ndarray  # float32 (N, 2) pixel (x, y)
    part_ids: np.ndarray  # uint8 (N,) in 0..7
    visible: np.ndarray  # bool (N,)

    def _check(self) -> None:
        dims: dict[str, int] = {}
        limits = {"N": MAX_TRACKS}
        self._array("points", np.float32, ("N", 2), dims=dims, max_dims=limits, finite=True)
        self._array("part_ids", np.uint8, ("N",), dims=dims, lo=0, hi=MAX_PART_ID)
        self._array("visible", np.bool_, ("N",), dims=dims)


@register
@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class BoxFrame(DataMessage):
    """Up to 8 oriented part boxes in the world frame; K may be 0.

    Invalid boxes (``valid[k]`` False) may hold any finite corners.
    """

    TAG: ClassVar[str] = "boxes"
    _ARRAYS: ClassVar[dict[str, _ArraySpec]] = {
        "corners": (np.float32, (-1, 8, 3)),
        "part_ids": (np.uint8, (-1,)),
        "valid": (np.bool_, (-1,)),
        "confidence": (np.float32, (-1,)),
    }
    corners: np.ndarray  # float32 (K, 8, 3) metres, world frame
    part_ids: np.ndarray  # uint8 (K,) in 0..7
    valid: np.ndarray  # bool (K,)
    confidence: np.ndarray  # float32 (K,) in [0, 1]

    def _check(self) -> None:
        dims: dict[str, int] = {}
        limits = {"K": MAX_BOXES}
        self._array("corners", np.float32, ("K", 8, 3), dims=dims, max_dims=limits, finite=True)
        self._array("part_ids", np.uint8, ("K",), dims=dims, lo=0, hi=MAX_PART_ID)
        self._array("valid", np.bool_, ("K",), dims=dims)
        self._array("confidence", np.float32, ("K",), dims=dims, finite=True, lo=0.0, hi=1.0)


@register
@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class SkeletonFrame(DataMessage):
    """22-joint pose in HumanML3D joint order (:data:`JOINT_NAMES`).

    Joints: pelvis, l_hip, r_hip, spine1, l_knee, r_knee, spine2, l_ankle,
    r_ankle, spine3, l_foot, r_foot, neck, l_collar, r_collar, head, l_shoulder,
    r_shoulder, l_elbow, r_elbow, l_wrist, r_wrist.  World frame: right-handed,
    metres, +Y up, the character faces +Z, its left is +X.  ``rotations`` are
    LOCAL (parent-relative) unit quaternions in (w, x, y, z) order, norm within
    :data:`QUAT_NORM_TOL` of 1.  ``foot_contacts`` follows
    :data:`FOOT_CONTACT_JOINTS`: (left ankle, left foot, right ankle, right foot).
    """

    TAG: ClassVar[str] = "skeleton"
    _ARRAYS: ClassVar[dict[str, _ArraySpec]] = {
        "positions": (np.float32, (NUM_JOINTS, 3)),
        "rotations": (np.float32, (NUM_JOINTS, 4)),
        "root_translation": (np.float32, (3,)),
        "foot_contacts": (np.bool_, (4,)),
    }
    positions: np.ndarray  # float32 (22, 3) world metres
    rotations: np.ndarray  # float32 (22, 4) local joint rotations, unit (w, x, y, z)
    root_translation: np.ndarray  # float32 (3,) world metres
    foot_contacts: np.ndarray  # bool (4,) in FOOT_CONTACT_JOINTS order

    def _check(self) -> None:
        self._array("positions", np.float32, (NUM_JOINTS, 3), finite=True)
        rotations = self._array("rotations", np.float32, (NUM_JOINTS, 4), finite=True)
        norms = np.linalg.norm(rotations.astype(np.float64), axis=1)
        bad = np.flatnonzero(np.abs(norms - 1.0) > QUAT_NORM_TOL)
        if bad.size:
            i = int(bad[0])
            raise MessageError(
                self._f("rotations"),
                f"joint {i} ({JOINT_NAMES[i]}) has quaternion norm {norms[i]:.6g}; "
                f"expected 1 within {QUAT_NORM_TOL} (unit (w, x, y, z))",
            )
        self._array("root_translation", np.float32, (3,), finite=True)
        self._array("foot_contacts", np.bool_, (4,))


# -------------------------------------------------------------- control types


@register
@dataclass(frozen=True, slots=True, kw_only=True)
class Click(ControlMessage):
    """A click at pixel (x, y) of frame ``frame_id`` on ``part`` (or ground)."""

    TAG: ClassVar[str] = "click"
    _SCALARS: ClassVar[tuple[str, ...]] = ("x", "y", "part", "frame_id", "positive")
    x: float
    y: float
    part: int  # 0..7, or GROUND_PART for the ground board
    frame_id: int
    positive: bool = True  # False: "this is not the part" (negative prompt)

    def _check(self) -> None:
        self._scalar("x", check_float, 0.0, MAX_WIDTH)
        self._scalar("y", check_float, 0.0, MAX_HEIGHT)
        self._scalar("part", check_int, GROUND_PART, MAX_PART_ID)
        self._scalar("frame_id", check_int, 0, _MAX_U64)
        self._scalar("positive", check_bool)


@register
@dataclass(frozen=True, slots=True, kw_only=True)
class TextPrompt(ControlMessage):
    TAG: ClassVar[str] = "text"
    _SCALARS: ClassVar[tuple[str, ...]] = ("text",)
    text: str  # at most MAX_TEXT_CHARS characters

    def _check(self) -> None:
        self._scalar("text", check_str, MAX_TEXT_CHARS)


@register
@dataclass(frozen=True, slots=True, kw_only=True)
class Reset(ControlMessage):
    TAG: ClassVar[str] = "reset"


@register
@dataclass(frozen=True, slots=True, kw_only=True)
class Keyframe(ControlMessage):
    TAG: ClassVar[str] = "keyframe"
    _SCALARS: ClassVar[tuple[str, ...]] = ("label",)
    label: str = ""  # at most MAX_LABEL_CHARS characters

    def _check(self) -> None:
        self._scalar("label", check_str, MAX_LABEL_CHARS)


@register
@dataclass(frozen=True, slots=True, kw_only=True)
class RecordStart(ControlMessage):
    """Start recording into folder ``name`` (a single safe path component)."""

    TAG: ClassVar[str] = "rec_start"
    _SCALARS: ClassVar[tuple[str, ...]] = ("name",)
    name: str  # [A-Za-z0-9._-]{1,128}, no leading dot

    def _check(self) -> None:
        name = self._scalar("name", check_str, MAX_RECORD_NAME_CHARS, 1)
        if not _RECORD_NAME.fullmatch(name):
            raise MessageError(
                self._f("name"),
                f"must use only [A-Za-z0-9._-] and not start with '.', got {name!r}",
            )


@register
@dataclass(frozen=True, slots=True, kw_only=True)
class RecordStop(ControlMessage):
    TAG: ClassVar[str] = "rec_stop"


# ---------------------------------------------------------------------- codec


def _header(msg: Message, inline: bool) -> tuple[dict[str, object], list[memoryview]]:
    if not isinstance(msg, _Message) or MESSAGE_TYPES.get(msg.TAG) is not type(msg):
        raise TypeError(f"not a registered message: {type(msg).__name__}")
    header: dict[str, object] = {"v": SCHEMA_VERSION, "t": msg.TAG}
    header.update(msg._wire_fields())
    parts: list[memoryview] = []
    for name in msg._BLOBS:
        arr = getattr(msg, name)
        if arr is None:
            header[name] = None
        elif inline:
            header[name] = array_buffer(arr)
        else:
            parts.append(array_buffer(arr))
            header[name] = len(parts)  # index of the part that carries it
    return header, parts


def encode(msg: Message) -> list[bytes | memoryview]:
    """Multipart encoding: msgpack header, then zero-copy buffer parts."""
    header, parts = _header(msg, inline=False)
    return [pack(header, MAX_HEADER_BYTES), *parts]


def encode_single(msg: Message) -> bytes:
    """One self-contained part (buffers inline), for CONFLATE sockets."""
    header, _ = _header(msg, inline=True)
    return pack(header, MAX_SINGLE_BYTES)


def _decode(parts: list[memoryview], max_bytes: int, max_bin: int) -> Message:
    header = unpack(
        parts[0],
        max_bytes=max_bytes,
        max_bin_len=max_bin,
        max_str_len=_MAX_STR_BYTES,
        max_array_len=_MAX_ARRAY_LEN,
        max_map_len=_MAX_MAP_LEN,
    )
    if not isinstance(header, dict) or not all(isinstance(k, str) for k in header):
        raise MessageError("header", "expected a msgpack map with str keys")
    version = header.pop("v", None)
    if type(version) is not int or version != SCHEMA_VERSION:
        raise MessageError(
            "v",
            f"unsupported schema version {version!r}; this decoder reads "
            f"only version {SCHEMA_VERSION}",
        )
    tag = header.pop("t", None)
    if not isinstance(tag, str) or tag not in MESSAGE_TYPES:
        raise MessageError("t", f"unknown message type {tag!r}")
    cls = MESSAGE_TYPES[tag]
    reader = _Reader(tag, header, parts)
    kwargs = cls._from_wire(reader)
    reader.finish()
    return cls(**kwargs)


def decode(parts: Sequence[bytes | memoryview | bytearray]) -> Message:
    """Decode a multipart message; raises only :class:`MessageError`.

    Parts may be any contiguous buffer (bytes, memoryview, zmq.Frame).  Pixel
    and depth arrays are views of their parts, not copies.
    """
    if isinstance(parts, bytes | bytearray | memoryview | str):
        raise MessageError("parts", "expected a sequence of parts; use decode_single")
    try:
        items = list(parts)
    except TypeError:
        raise MessageError("parts", "expected a sequence of parts") from None
    if not 1 <= len(items) <= MAX_PARTS:
        raise MessageError("parts", f"expected 1 to {MAX_PARTS} parts, got {len(items)}")
    buffers = [as_buffer(part, i) for i, part in enumerate(items)]
    return _decode(buffers, MAX_HEADER_BYTES, MAX_HEADER_BYTES)


def decode_single(data: bytes | memoryview | bytearray) -> Message:
    """Decode an :func:`encode_single` part; raises only :class:`MessageError`."""
    max_bin = max(MAX_HEADER_BYTES, MAX_WIDTH * MAX_HEIGHT * 3)
    return _decode([as_buffer(data, 0)], MAX_SINGLE_BYTES, max_bin)
