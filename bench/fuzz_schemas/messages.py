"""The message decoders: valid encodings (multipart and single-part) mangled by header edits,
byte operations, splices, nesting, declared-huge sizes and part edits (``msg.<tag>``), and
headers at every msgpack limit (``msgpack.limits``); :func:`check_message`, the invariants of
a decoded message, used by every schema that gets messages out.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
from hypothesis import strategies as st

from bench.fuzz_schemas.common import (
    ACCEPTED,
    BYTE_OPS,
    DECLARED_HUGE,
    POS,
    REJECTED,
    Crash,
    Schema,
    add_field,
    around,
    deep,
    mutate,
    values,
)
from bench.fuzz_schemas.valid import ANY_VALID, VALID
from rt import messages as m
from rt.messages import MESSAGE_TYPES, MessageError, decode, decode_single, encode, encode_single

_KEYS = ["v", "t", "zz", "frame_id", "capture_ns", "stamps", "control_id", "sent_ns", "width",
         "height", "pixel_format", "pixels", "depth", "labels", "points", "part_ids", "corners",
         "text", "x", "part"]
_HEADER_VALUE = (values() | st.sampled_from(sorted(MESSAGE_TYPES))
                 | st.integers(-2, 4) | st.binary(max_size=8))


@dataclass(frozen=True)
class MessageCase:
    """One wire input: ``parts`` for :func:`decode` (``single``: one part for
    :func:`decode_single`), made from a valid ``tag`` message by ``how``."""

    tag: str
    single: bool
    parts: tuple[bytes, ...]
    how: str


def _header_edit(draw: st.DrawFn, header: bytes) -> bytes:
    h = msgpack.unpackb(header, raw=False)
    for _ in range(draw(st.integers(1, 3))):
        key = draw(st.sampled_from(sorted(h) + _KEYS))
        if draw(st.booleans()) or key not in h:
            h[key] = draw(_HEADER_VALUE)
        else:
            del h[key]
    return msgpack.packb(h, use_bin_type=True)


def _parts_edit(draw: st.DrawFn, parts: list[bytes]) -> list[bytes]:
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["drop", "dup", "append", "empty", "swap"]))
        i = draw(st.integers(0, max(0, len(parts) - 1)))
        if op == "drop" and parts:
            del parts[i]
        elif op == "dup" and parts:
            parts.insert(i, parts[i])
        elif op == "append":
            parts.append(draw(st.binary(max_size=64)))
        elif op == "empty":
            parts.insert(i, b"")
        elif op == "swap" and len(parts) > 1:
            parts[0], parts[-1] = parts[-1], parts[0]
    return parts


@st.composite
def message_cases(draw: st.DrawFn, tags: tuple[str, ...] | None = None,
                  single: bool | None = None) -> MessageCase:
    """A valid message of one of ``tags``, encoded multipart or single-part, then mangled."""
    tag = draw(st.sampled_from(tags or sorted(VALID)))
    msg = draw(VALID[tag])
    one = draw(st.booleans()) if single is None else single
    parts = [encode_single(msg)] if one else [bytes(p) for p in encode(msg)]
    hows = ["valid", "header", "bytes", "splice", "random", "nest", "declared"]
    how = draw(st.sampled_from(hows if one else [*hows, "parts"]))
    if how == "header":
        parts[0] = _header_edit(draw, parts[0])
    elif how == "bytes":
        i = draw(st.integers(0, len(parts) - 1))
        parts[i] = mutate(parts[i], draw(st.lists(BYTE_OPS, min_size=1, max_size=4)))
    elif how == "splice":
        other = draw(ANY_VALID)
        donor = encode_single(other) if one else bytes(encode(other)[0])
        a, b = draw(POS) % (len(parts[0]) + 1), draw(POS) % (len(donor) + 1)
        parts[0] = parts[0][:a] + donor[b:]
    elif how == "random":
        parts = draw(st.lists(st.binary(max_size=96), min_size=1, max_size=1 if one else 4))
    elif how == "nest":
        depth = draw(st.sampled_from([16, 100, 511, 512, 513, 1000, 5000]))
        parts[0] = add_field(parts[0], draw(st.sampled_from(_KEYS)),
                             deep(depth, draw(st.sampled_from(["array", "map"]))))
    elif how == "declared":
        raw = draw(st.sampled_from(DECLARED_HUGE)) + draw(st.binary(max_size=16))
        parts[0] = add_field(parts[0], draw(st.sampled_from(_KEYS)), raw)
    elif how == "parts":
        parts = _parts_edit(draw, parts) or [b""]
    return MessageCase(tag, one, tuple(parts), how)


def _wire_view(parts: tuple[bytes, ...] | list) -> dict[str, Any]:
    """The content of an encoding: its header with every blob resolved to its bytes (parts
    and zlib streams), for comparing an input with the re-encoding of what it decoded to."""
    header = msgpack.unpackb(parts[0], raw=False)
    cls = MESSAGE_TYPES[header["t"]]
    for name in cls._BLOBS:
        if type(header.get(name)) is int:
            header[name] = bytes(parts[header[name]])
    if cls is m.PartMasks:
        header["labels"] = zlib.decompress(header["labels"])
    return {k: bytes(v) if isinstance(v, bytes | memoryview) else v for k, v in header.items()}


def check_message(msg: m.Message, wire: tuple[bytes, ...] | list | None = None) -> None:
    """Invariants of a decoded message: a registered type, read-only arrays, multipart and
    single-part re-encodings decode back to it, and (given its ``wire`` input) the same
    content as the input."""
    if not isinstance(msg, m.DataMessage | m.ControlMessage) or MESSAGE_TYPES.get(
            msg.TAG) is not type(msg):
        raise Crash(f"decoded to {type(msg).__name__}, not a registered message type")
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        if isinstance(v, np.ndarray) and v.flags.writeable:
            raise Crash(f"{msg.TAG}.{f.name} decoded writeable")
    multi = encode(msg)
    if decode(multi) != msg or decode_single(encode_single(msg)) != msg:
        raise Crash(f"{msg.TAG}: the re-encoding does not decode to the same message")
    if wire is not None and _wire_view(wire) != _wire_view(multi):
        raise Crash(f"{msg.TAG}: the decoded message re-encodes to other content than the input")


def decode_case(case: MessageCase) -> m.Message:
    return decode_single(case.parts[0]) if case.single else decode(list(case.parts))


class MessageSchema(Schema):
    """``decode`` / ``decode_single`` of one message type's encodings, mangled."""

    def __init__(self, tag: str) -> None:
        self.tag = tag
        self.name = f"msg.{tag}"
        self.what = f"rt.messages decode/decode_single of {MESSAGE_TYPES[tag].__name__}"

    def strategy(self) -> st.SearchStrategy:
        return message_cases((self.tag,))

    def check(self, case: MessageCase) -> str:
        try:
            msg = decode_case(case)
        except MessageError:
            return REJECTED
        check_message(msg, case.parts)
        return ACCEPTED


# ===================================================================== msgpack limits


@dataclass(frozen=True)
class LimitCase:
    """A message's header (``base``: its single-part encoding) with field ``key`` made a
    container or string of ``n`` elements / bytes at a msgpack limit, or the whole part
    ``n`` bytes long (``what`` = "bytes")."""

    what: str
    n: int
    base: bytes
    key: str

    def build(self) -> bytes | memoryview:
        w, n = self.what, self.n
        h = msgpack.unpackb(self.base, raw=False)
        if w == "map":  # a header map of n entries
            h.update({f"k{i}": i for i in range(n - len(h))})
        elif w == "array":
            h[self.key] = list(range(n))
        elif w == "str":
            h[self.key] = "s" * n
        elif w == "bin":
            h[self.key] = b"\x00" * n
        elif w == "nest":
            return add_field(msgpack.packb(h), self.key, deep(n))
        elif w == "declared":
            return add_field(msgpack.packb(h), self.key, DECLARED_HUGE[n])
        elif w == "bytes":  # a part of exactly n bytes
            return _zeros(n)
        return msgpack.packb(h, use_bin_type=True)


_ZEROS: list[bytearray] = []


def _zeros(n: int) -> memoryview:
    """A shared zero buffer of at least n bytes (the over-limit parts are never copied)."""
    if not _ZEROS or len(_ZEROS[0]) < n:
        _ZEROS[:] = [bytearray(n)]
    return memoryview(_ZEROS[0])[:n]


class LimitsSchema(Schema):
    name = "msgpack.limits"
    what = "message decoders at the msgpack map/array/str/bin/depth/size limits"

    def strategy(self) -> st.SearchStrategy:
        sizes = st.one_of(
            st.tuples(st.just("map"), around(m._MAX_MAP_LEN) | st.just(300)),
            st.tuples(st.just("array"), around(m._MAX_ARRAY_LEN)),
            st.tuples(st.just("str"), around(m._MAX_STR_BYTES)),
            st.tuples(st.just("bin"), around(m.MAX_HEADER_BYTES - 64)
                      | around(m.MAX_HEADER_BYTES)),
            st.tuples(st.just("nest"), st.sampled_from([100, 511, 512, 1000, 100000])),
            st.tuples(st.just("declared"), st.integers(0, len(DECLARED_HUGE) - 1)),
            st.tuples(st.just("bytes"), around(m.MAX_HEADER_BYTES)
                      | around(m.MAX_SINGLE_BYTES)),
        )
        return st.builds(lambda wn, base, key: LimitCase(*wn, base, key), sizes,
                         ANY_VALID.map(encode_single), st.sampled_from(_KEYS))

    def check(self, case: LimitCase) -> str:
        data = case.build()
        outcomes = []
        for fn in (lambda: decode([data]), lambda: decode_single(data)):
            try:
                check_message(fn())
                outcomes.append(ACCEPTED)
            except MessageError:
                outcomes.append(REJECTED)
        return ACCEPTED if ACCEPTED in outcomes else REJECTED
