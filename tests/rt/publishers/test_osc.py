"""The hand-written OSC encoder, checked against python-osc's decoder (property tests)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage

from rt.publishers.osc import (
    MAX_DATAGRAM_BYTES,
    OscError,
    encode_bundle,
    encode_message,
    pack_bundles,
)

_text = st.text(st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)),
                max_size=20)
_arg = st.one_of(
    _text,
    st.integers(-(2**31), 2**31 - 1),
    st.floats(allow_nan=False, allow_infinity=False, width=32),
    st.booleans(),
    st.binary(max_size=12),
)


def type_tags(dgram: bytes) -> str:
    end = dgram.index(b"\x00")
    start = (end + 4) & ~3  # the address is padded to a multiple of 4
    return dgram[start:dgram.index(b"\x00", start)].decode()


@settings(max_examples=150, deadline=None)
@given(address=st.from_regex(r"/[a-zA-Z]{1,8}(/[a-zA-Z]{1,8}){0,3}", fullmatch=True),
       args=st.lists(_arg, max_size=8))
def test_python_osc_decodes_every_message(address: str, args: list) -> None:
    dgram = encode_message(address, args)
    assert len(dgram) % 4 == 0
    msg = OscMessage(dgram)
    assert msg.address == address
    assert len(msg.params) == len(args)
    for got, want in zip(msg.params, args, strict=True):
        if isinstance(want, float):
            assert got == struct.unpack(">f", struct.pack(">f", want))[0]  # float32, exactly
        else:
            assert got == want


def test_numpy_scalars_are_float32_and_int32() -> None:
    dgram = encode_message("/a", [np.float32(1.5), np.float64(2.25), np.int64(7), "x"])
    assert type_tags(dgram) == ",ffis"  # never 'd' or 'h'
    assert OscMessage(dgram).params == [1.5, 2.25, 7, "x"]


@settings(max_examples=60, deadline=None)
@given(sizes=st.lists(st.integers(0, 60), min_size=1, max_size=60))
def test_bundles_keep_order_and_stay_under_the_datagram_limit(sizes: list[int]) -> None:
    msgs = [encode_message("/m", [i, "p" * n]) for i, n in enumerate(sizes)]
    bundles = pack_bundles(msgs)
    received = []
    for b in bundles:
        assert len(b) <= MAX_DATAGRAM_BYTES
        assert OscBundle.dgram_is_bundle(b)
        received += [m.params[0] for m in OscBundle(b)]
    assert received == list(range(len(sizes)))


def test_bundle_timetag_immediately() -> None:
    b = OscBundle(encode_bundle([encode_message("/x", [1])]))
    assert b.num_contents == 1 and b.timestamp == 0  # python-osc maps time tag 1 to 0


def test_bad_input_is_named() -> None:
    with pytest.raises(OscError, match="non-finite"):
        encode_message("/x", [float("nan")])
    with pytest.raises(OscError, match="start with '/'"):
        encode_message("x", [])
    with pytest.raises(OscError, match="int32"):
        encode_message("/x", [2**40])
    with pytest.raises(OscError, match="cannot encode"):
        encode_message("/x", [object()])
    with pytest.raises(OscError, match="cannot fit"):
        pack_bundles([encode_message("/x", ["y" * 2000])])
