"""Generic codec helpers behind :mod:`rt.messages`.

Nothing here knows about message types.  This module holds the one error type
(:class:`MessageError`), the scalar and array validators every message's
``__post_init__`` uses (so encoder and decoder share one validator), and the
byte-level helpers: bounded msgpack, zero-copy array buffers, bomb-safe zlib.

All multi-byte array data on the wire is little-endian.  Dtypes are never read
from the wire: the schema in :mod:`rt.messages` names them.
"""

import math
import numbers
import zlib
from collections.abc import Mapping
from typing import Any

import msgpack
import numpy as np

__all__ = [
    "MessageError",
    "array_buffer",
    "array_bytes",
    "array_from_buffer",
    "as_buffer",
    "check_array",
    "check_bool",
    "check_choice",
    "check_float",
    "check_int",
    "check_str",
    "deflate",
    "inflate_exact",
    "pack",
    "unpack",
]

Buffer = bytes | bytearray | memoryview
Dim = int | str  # a fixed size, or a symbol such as "K" bound by the data


class MessageError(ValueError):
    """Invalid message content or malformed wire data.

    ``field`` names the offending field, qualified by the message's type tag
    (``"boxes.corners"``), or one of ``"parts"``, ``"header"``, ``"v"``, ``"t"``
    for envelope problems.  ``str(err)`` is ``"<field>: <reason>"``.
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


def _short_repr(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


# --------------------------------------------------------------------------
# Scalars.  Python and numpy scalars are accepted and normalised to Python
# int / float / bool / str, so msgpack can pack them and equality is exact.


def check_int(field: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        raise MessageError(field, f"expected an integer, got {type(value).__name__}")
    result = int(value)
    if not lo <= result <= hi:
        raise MessageError(field, f"expected an integer in [{lo}, {hi}], got {result}")
    return result


def check_float(field: str, value: object, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise MessageError(field, f"expected a number, got {type(value).__name__}")
    result = float(value)
    if not math.isfinite(result):
        raise MessageError(field, f"expected a finite number, got {result}")
    if not lo <= result <= hi:
        raise MessageError(field, f"expected a number in [{lo}, {hi}], got {result}")
    return result


def check_bool(field: str, value: object) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise MessageError(field, f"expected a bool, got {type(value).__name__}")
    return bool(value)


def check_str(field: str, value: object, max_chars: int, min_chars: int = 0) -> str:
    if not isinstance(value, str):
        raise MessageError(field, f"expected a str, got {type(value).__name__}")
    if len(value) > max_chars:
        raise MessageError(field, f"is {len(value)} characters long; the limit is {max_chars}")
    if len(value) < min_chars:
        raise MessageError(field, f"must be at least {min_chars} characters long")
    if not value.isascii():  # a lone surrogate ("\ud800" from JSON) has no UTF-8 encoding
        try:
            value.encode("utf-8")
        except UnicodeEncodeError as e:
            raise MessageError(field, f"is not valid Unicode (a lone surrogate at character "
                               f"{e.start})") from None
    return value


def check_choice(field: str, value: object, choices: Mapping[str, object]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise MessageError(field, f"expected one of {sorted(choices)}, got {_short_repr(value)}")
    return value


# --------------------------------------------------------------------------
# Arrays.


def _fmt_shape(shape: tuple[Dim, ...]) -> str:
    inner = ", ".join(str(d) for d in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"


def check_array(
    field: str,
    value: object,
    dtype: type[np.generic],
    shape: tuple[Dim, ...],
    *,
    dims: dict[str, int] | None = None,
    max_dims: Mapping[str, int] | None = None,
    finite: bool = False,
    lo: float | None = None,
    hi: float | None = None,
) -> np.ndarray:
    """Validate ``value`` and return a read-only, C-contiguous view of it.

    ``shape`` mixes fixed sizes and symbols.  A symbol already in ``dims``
    must match; an unbound one is bound (``dims`` is updated in place, so
    later arrays of the same message must agree) and checked against
    ``max_dims``.  Floating arrays of another precision are cast to ``dtype``
    (then checked for NaN/inf when ``finite``); any other dtype mismatch is an
    error.  No copy is made when the array already conforms: the caller hands
    the buffer over and must not write to it afterwards.
    """
    if not isinstance(value, np.ndarray):
        raise MessageError(
            field,
            f"expected a numpy array of {np.dtype(dtype).name}, got {type(value).__name__}",
        )
    want = np.dtype(dtype)
    arr = np.asarray(value)
    got = arr.dtype
    if got != want:
        same_kind = got.kind == want.kind and (
            got.kind == "f" or got.itemsize == want.itemsize  # precision/byte order
        )
        if not same_kind:
            raise MessageError(field, f"expected dtype {want.name}, got {got.name}")
        with np.errstate(all="ignore"):  # float64 overflow -> inf, caught below
            arr = arr.astype(want)

    bound = dims if dims is not None else {}
    limits = max_dims or {}
    new: dict[str, int] = {}
    ok = arr.ndim == len(shape)
    if ok:
        for want_d, got_d in zip(shape, arr.shape, strict=True):
            if isinstance(want_d, int):
                ok = ok and want_d == got_d
            elif want_d in bound or want_d in new:
                ok = ok and {**bound, **new}[want_d] == got_d
            else:
                new[want_d] = got_d
                ok = ok and got_d <= limits.get(want_d, got_d)
    if not ok:
        conds: list[str] = []
        for sym in dict.fromkeys(d for d in shape if isinstance(d, str)):
            if sym in bound:
                conds.append(f"{sym} = {bound[sym]}")
            elif sym in limits:
                conds.append(f"{sym} <= {limits[sym]}")
        with_ = f" with {', '.join(conds)}" if conds else ""
        got_shape = tuple(int(d) for d in arr.shape)
        raise MessageError(field, f"expected shape {_fmt_shape(shape)}{with_}, got {got_shape}")
    bound.update(new)

    arr = np.ascontiguousarray(arr)
    if want.kind == "b" and arr.size and arr.view(np.uint8).max() > 1:
        raise MessageError(field, "bool array holds bytes other than 0 and 1")
    if finite and not np.isfinite(arr).all():
        raise MessageError(field, "contains NaN or inf")
    if arr.size and (lo is not None or hi is not None):
        mn, mx = arr.min(), arr.max()
        if (lo is not None and mn < lo) or (hi is not None and mx > hi):
            raise MessageError(field, f"values must be in [{lo}, {hi}], got min {mn}, max {mx}")
    out = arr.view()
    out.setflags(write=False)
    return out


def _wire_dtype(dtype: type[np.generic] | np.dtype[Any]) -> np.dtype[Any]:
    return np.dtype(dtype).newbyteorder("<")


def array_bytes(arr: np.ndarray) -> bytes:
    """Copy ``arr`` into little-endian bytes (for small inline arrays)."""
    return np.ascontiguousarray(arr, dtype=_wire_dtype(arr.dtype)).tobytes()


def array_buffer(arr: np.ndarray) -> memoryview:
    """Zero-copy flat byte view of a C-contiguous array (little-endian hosts)."""
    le = np.ascontiguousarray(arr, dtype=_wire_dtype(arr.dtype))
    return memoryview(le.reshape(-1).view(np.uint8))


def array_from_buffer(
    field: str, data: object, dtype: type[np.generic], shape: tuple[int, ...]
) -> np.ndarray:
    """View ``data`` as an array of ``dtype`` and ``shape`` without copying.

    One entry of ``shape`` may be -1 and is inferred from the byte count, which
    must then be a whole number of records; otherwise it must match exactly.
    The result is a plain array; run it through :func:`check_array`.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError(field, f"expected binary data, got {type(data).__name__}")
    want = _wire_dtype(dtype)
    nbytes = memoryview(data).nbytes
    record = want.itemsize * math.prod(d for d in shape if d != -1)
    if -1 in shape:
        if record == 0 or nbytes % record:
            raise MessageError(
                field,
                f"{nbytes} bytes is not a whole number of {want.name} records of "
                f"shape {_fmt_shape(tuple('*' if d == -1 else d for d in shape))} "
                f"({record} bytes each)",
            )
        shape = tuple(nbytes // record if d == -1 else d for d in shape)
    elif nbytes != record:
        raise MessageError(
            field,
            f"expected {record} bytes for {want.name} shape {shape}, got {nbytes}",
        )
    if want.kind == "b":
        raw = np.frombuffer(data, dtype=np.uint8)
        if raw.size and raw.max() > 1:
            raise MessageError(field, "bool array holds bytes other than 0 and 1")
        return raw.view(np.bool_).reshape(shape)
    return np.frombuffer(data, dtype=want).reshape(shape)


# --------------------------------------------------------------------------
# Bytes: parts, msgpack, zlib.


def as_buffer(part: object, index: int) -> memoryview:
    """Flat byte memoryview of one received part (bytes, zmq.Frame, ...)."""
    try:
        view = memoryview(part)  # type: ignore[arg-type]
        if view.ndim != 1 or view.format != "B":
            view = view.cast("B")
    except (TypeError, ValueError) as exc:
        raise MessageError(
            "parts", f"part {index} is not a contiguous bytes-like object ({exc})"
        ) from None
    return view


def pack(obj: Mapping[str, object], max_bytes: int, field: str = "header") -> bytes:
    data: bytes = msgpack.packb(obj, use_bin_type=True)
    if len(data) > max_bytes:
        raise MessageError(field, f"encodes to {len(data)} bytes; the limit is {max_bytes}")
    return data


def unpack(
    data: memoryview,
    *,
    max_bytes: int,
    max_bin_len: int,
    max_str_len: int,
    max_array_len: int,
    max_map_len: int,
    field: str = "header",
) -> object:
    """Bounded msgpack decode; every failure becomes :class:`MessageError`."""
    if data.nbytes > max_bytes:
        raise MessageError(field, f"is {data.nbytes} bytes; the limit is {max_bytes}")
    try:
        return msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            max_bin_len=max_bin_len,
            max_str_len=max_str_len,
            max_array_len=max_array_len,
            max_map_len=max_map_len,
            max_ext_len=0,
        )
    except (msgpack.UnpackException, ValueError, TypeError, OverflowError) as exc:
        # msgpack raises a zoo (ExtraData, OutOfData, FormatError, StackError, limit
        # and UTF-8 ValueErrors); callers see exactly one type.
        raise MessageError(field, f"malformed msgpack ({type(exc).__name__}: {exc})") from None


def deflate(data: memoryview | bytes) -> bytes:
    return zlib.compress(data, 1)  # level 1: masks are mostly runs; speed matters


def inflate_exact(field: str, data: object, size: int) -> bytes:
    """Decompress a zlib stream that must expand to exactly ``size`` bytes.

    Bomb-safe: never produces more than ``size + 1`` bytes of output.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError(field, f"expected binary data, got {type(data).__name__}")
    inflater = zlib.decompressobj()
    try:
        out = inflater.decompress(data, size or 1)  # max_length=0 means unlimited
        if not inflater.eof and inflater.decompress(inflater.unconsumed_tail, 1):
            raise MessageError(field, f"decompresses to more than {size} bytes")
    except zlib.error as exc:
        raise MessageError(field, f"corrupt zlib data ({exc})") from None
    if not inflater.eof:
        raise MessageError(field, "truncated zlib data")
    if inflater.unused_data:
        raise MessageError(field, "trailing bytes after zlib data")
    if len(out) != size:
        raise MessageError(field, f"decompresses to {len(out)} bytes, expected {size}")
    return out
