"""A minimal OSC 1.0 encoder: messages and bundles, as UDP datagrams (no dependencies).

Wire format (opensoundcontrol.org, OSC 1.0): a message is the address pattern, the type tag
string (``,`` then one letter per argument) and the arguments, every string NUL-terminated
and padded with NULs to a multiple of 4 bytes, numbers big-endian. Supported argument types:
``str`` -> ``s``, ``float`` (and numpy floats) -> ``f`` (float32), ``int`` (and numpy ints)
-> ``i`` (int32), ``bool`` -> ``T``/``F``, ``bytes`` -> ``b`` (blob). Doubles are never sent:
receivers such as VMC expect float32.

A bundle is ``#bundle\\0``, an 8-byte NTP time tag (1 = "immediately") and elements, each an
int32 size then the message. :func:`pack_bundles` groups messages greedily into bundles no
bigger than ``max_bytes``, so each datagram fits one Ethernet frame without IP fragmentation
(1472 = 1500 MTU - 20 IP - 8 UDP header bytes).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import numpy as np

#: Largest UDP payload that travels unfragmented on a 1500-byte MTU link.
MAX_DATAGRAM_BYTES = 1472
#: Largest OSC message :func:`encode_message` builds: the largest UDP payload over IPv4 (an
#: over-size argument list is refused before it is encoded, not after).
MAX_MESSAGE_BYTES = 65507
TIMETAG_IMMEDIATELY = 1
_BUNDLE_HEAD = b"#bundle\x00"

OscArg = str | float | int | bool | bytes | np.floating | np.integer


class OscError(ValueError):
    """An argument that cannot be encoded or a message that cannot fit a datagram."""


def _pad(data: bytes) -> bytes:
    return data + b"\x00" * (-len(data) % 4)


def _string(s: str) -> bytes:
    raw = s.encode("utf-8")
    if b"\x00" in raw:
        raise OscError(f"OSC string {s!r} contains a NUL byte")
    return _pad(raw + b"\x00")


def encode_message(address: str, args: Sequence[OscArg] = ()) -> bytes:
    """One OSC message. address: ``/``-separated pattern; args: see module docstring. OscError
    for an argument that cannot be encoded or a message over :data:`MAX_MESSAGE_BYTES`."""
    # Characters and items bound the encoded bytes from below: an over-size message is
    # refused before anything is encoded.
    bound = len(address) + len(args) + sum(len(a) for a in args
                                           if isinstance(a, str | bytes | bytearray))
    if bound > MAX_MESSAGE_BYTES:
        raise OscError(f"OSC message to {address[:40]!r} with {len(args)} arguments is over "
                       f"the {MAX_MESSAGE_BYTES}-byte limit")
    if not address.startswith("/"):
        raise OscError(f"OSC address {address[:40]!r} must start with '/'")
    tags = [","]
    body: list[bytes] = []
    for i, a in enumerate(args):
        if isinstance(a, bool | np.bool_):
            tags.append("T" if a else "F")
        elif isinstance(a, str):
            tags.append("s")
            body.append(_string(a))
        elif isinstance(a, int | np.integer):
            if not -(2**31) <= int(a) < 2**31:
                raise OscError(f"{address} argument {i}: {a} does not fit int32")
            tags.append("i")
            body.append(struct.pack(">i", int(a)))
        elif isinstance(a, float | np.floating):
            if not math.isfinite(float(a)):
                raise OscError(f"{address} argument {i}: non-finite float {a}")
            try:
                packed = struct.pack(">f", float(a))
            except OverflowError:  # finite as a double, beyond float32 (|a| > 3.4e38)
                raise OscError(f"{address} argument {i}: {a} does not fit float32") from None
            tags.append("f")
            body.append(packed)
        elif isinstance(a, bytes | bytearray):
            tags.append("b")
            body.append(struct.pack(">i", len(a)) + _pad(bytes(a)))
        else:
            raise OscError(f"{address} argument {i}: cannot encode {type(a).__name__}")
    out = _string(address) + _string("".join(tags)) + b"".join(body)
    if len(out) > MAX_MESSAGE_BYTES:
        raise OscError(f"OSC message to {address[:40]!r} is {len(out)} bytes; the limit is "
                       f"{MAX_MESSAGE_BYTES}")
    return out


def encode_bundle(messages: Sequence[bytes], timetag: int = TIMETAG_IMMEDIATELY) -> bytes:
    """A bundle of already encoded messages (or bundles)."""
    parts = [_BUNDLE_HEAD, struct.pack(">Q", timetag)]
    for m in messages:
        parts.append(struct.pack(">i", len(m)))
        parts.append(m)
    return b"".join(parts)


def bundle_overhead() -> int:
    """Bytes of a bundle's header (tag + time tag)."""
    return len(_BUNDLE_HEAD) + 8


def pack_bundles(messages: Sequence[bytes], max_bytes: int = MAX_DATAGRAM_BYTES,
                 timetag: int = TIMETAG_IMMEDIATELY) -> list[bytes]:
    """Messages in order, grouped greedily into as few bundles of <= ``max_bytes`` as fit."""
    out: list[bytes] = []
    group: list[bytes] = []
    size = bundle_overhead()
    for m in messages:
        need = 4 + len(m)
        if bundle_overhead() + need > max_bytes:
            raise OscError(f"an OSC message of {len(m)} bytes cannot fit a {max_bytes}-byte "
                           "bundle")
        if size + need > max_bytes:
            out.append(encode_bundle(group, timetag))
            group, size = [], bundle_overhead()
        group.append(m)
        size += need
    if group:
        out.append(encode_bundle(group, timetag))
    return out
