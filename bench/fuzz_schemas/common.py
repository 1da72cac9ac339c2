"""What every fuzz schema shares: the outcome names, :class:`Schema`, :class:`Crash`, and the
generic input strategies and byte-level mangling (scalars and values a hostile peer can send,
edge numbers, byte operations, deep nesting, msgpack prefixes declaring huge sizes).

An outcome is ``accepted`` (taken, invariants hold), ``rejected`` (refused with the documented
clean error) or ``crash`` (anything else); see :mod:`bench.fuzz_schemas`.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
from hypothesis import strategies as st

ACCEPTED, REJECTED, CRASH = "accepted", "rejected", "crash"
HANG_S = 10.0  # one case running longer than this is a hang
TOKEN = "fuzz-token"


class Crash(Exception):
    """An entry point misbehaved on an input (its text says how)."""


class Hang(Exception):
    """A case ran over :data:`HANG_S`."""


class Schema:
    """One fuzz target: ``strategy()`` of inputs, ``check(input)`` -> ACCEPTED / REJECTED
    (raises :class:`Crash`); ``open`` / ``close`` hold what it needs (sockets, a server)."""

    name = ""
    what = ""

    def strategy(self) -> st.SearchStrategy:
        raise NotImplementedError

    def check(self, case: Any) -> str:
        raise NotImplementedError

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass


# ===================================================================== generic strategies

_EDGE_INTS = [0, 1, -1, 2, 3, 7, 8, 255, 256, 4096, 4097, 2**31 - 1, 2**31, 2**32, 2**53 + 1,
              2**63 - 1, 2**63, 2**64 - 1, -(2**63)]
EDGE_FLOATS = [0.0, -0.0, 0.5, 1.0, -1.0, math.nan, math.inf, -math.inf, 3.4028235e38, 3.5e38,
               1e308, 5e-324, 4096.0, 4096.5, 639.999]
_EDGE_STRS = ["", "video", "boxes", "ground", "start", "offer", "v=0", "x" * 65, "x" * 1001,
              "\x00", "é" * 40, "\U0001f600"]


def scalars(binary: bool = True) -> st.SearchStrategy:
    """Scalars a hostile peer can put in msgpack (``binary``) or JSON."""
    out = [st.none(), st.booleans(), st.sampled_from(_EDGE_INTS), st.integers(-(2**63), 2**64 - 1),
           st.sampled_from(EDGE_FLOATS), st.floats(), st.text(max_size=12),
           st.sampled_from(_EDGE_STRS)]
    if binary:
        out += [st.binary(max_size=48),
                st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=4))]
    return st.one_of(out)


def values(binary: bool = True) -> st.SearchStrategy:
    """Any value: scalars, lists and maps of them, a few levels deep."""
    return st.recursive(scalars(binary), lambda inner: st.lists(inner, max_size=5)
                        | st.dictionaries(st.text(max_size=6), inner, max_size=4),
                        max_leaves=12)


#: Any JSON value (no bytes): scalars, lists and maps of them.
ANY_JSON = values(binary=False)


POS = st.integers(0, 1 << 16)
_BYTE = st.sampled_from([0x00, 0x7F, 0x80, 0x8F, 0x9F, 0xC0, 0xC1, 0xC2, 0xC4, 0xC6, 0xC7, 0xC9,
                         0xCC, 0xCF, 0xD3, 0xD4, 0xD9, 0xDB, 0xDC, 0xDD, 0xDE, 0xDF, 0xFF])
BYTE_OPS = st.one_of(
    st.tuples(st.just("cut"), POS),
    st.tuples(st.just("flip"), POS, st.integers(0, 7)),
    st.tuples(st.just("byte"), POS, _BYTE | st.integers(0, 255)),
    st.tuples(st.just("insert"), POS, st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("delete"), POS, st.integers(1, 64)),
    st.tuples(st.just("repeat"), POS, st.integers(1, 64), st.integers(2, 8)),
)


def mutate(data: bytes, ops: list[tuple]) -> bytes:
    """Apply byte-level operations (positions wrap around the data's length)."""
    b = bytearray(data)
    for op, pos, *args in ops:
        i = pos % (len(b) + 1)
        if op == "cut":
            del b[i:]
        elif op == "flip" and i < len(b):
            b[i] ^= 1 << args[0]
        elif op == "byte" and i < len(b):
            b[i] = args[0]
        elif op == "insert":
            b[i:i] = args[0]
        elif op == "delete":
            del b[i:i + args[0]]
        elif op == "repeat":
            b[i:i] = bytes(b[i:i + args[0]]) * (args[1] - 1)
    return bytes(b)


def deep(depth: int, kind: str = "array") -> bytes:
    """msgpack of ``depth`` nested one-element arrays (or maps) around nil."""
    return (b"\x91" if kind == "array" else b"\x81\xa1k") * depth + b"\xc0"


#: msgpack prefixes declaring 2**32 - 1 elements or bytes (map, array, str, bin, ext).
DECLARED_HUGE = [b"\xdf\xff\xff\xff\xff", b"\xdd\xff\xff\xff\xff", b"\xdb\xff\xff\xff\xff",
                 b"\xc6\xff\xff\xff\xff", b"\xc9\xff\xff\xff\xff\x01"]


def add_field(header: bytes, key: str, raw_value: bytes) -> bytes:
    """A msgpack map ``header`` with one more entry whose value is the raw bytes given."""
    n_byte = header[0]
    if 0x80 <= n_byte <= 0x8F:
        n, body = n_byte & 0x0F, header[1:]
    elif n_byte == 0xDE:
        n, body = int.from_bytes(header[1:3], "big"), header[3:]
    else:
        return header + raw_value
    n += 1
    prefix = bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big")
    return prefix + body + msgpack.packb(key) + raw_value


def around(limit: int) -> st.SearchStrategy:
    """The sizes ``limit - 1``, ``limit`` and ``limit + 1``."""
    return st.sampled_from([limit - 1, limit, limit + 1])


def short(value: Any, limit: int = 400) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 40] + f"... ({len(text)} chars)"
