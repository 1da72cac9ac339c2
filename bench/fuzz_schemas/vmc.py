"""The VMC / OSC senders: :class:`rt.publishers.vmc.VmcPublisher` fed skeleton frames with
NaN / inf / huge values and wrong shapes, ticks at any time and raw poses (``vmc.sender``), and
the OSC encoder on any address and arguments (``vmc.osc``); :func:`parse_osc` and
:func:`check_vmc`, an independent reader of what went on the wire and its invariants.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from bench.fuzz_schemas.common import (
    ACCEPTED,
    ANY_JSON,
    EDGE_FLOATS,
    REJECTED,
    Crash,
    Schema,
    scalars,
    short,
)
from bench.fuzz_schemas.valid import f32, skeletons
from rt import messages as m
from rt.messages import MessageError


def parse_osc(data: bytes) -> list[tuple[str, list]]:
    """The messages of an OSC packet (bundle or message); Crash when it is malformed."""

    def string(i: int) -> tuple[str, int]:
        end = data.index(b"\x00", i)
        return data[i:end].decode("utf-8"), (end + 4) & ~3

    try:
        if data.startswith(b"#bundle\x00"):
            out, i = [], 16
            while i < len(data):
                (n,) = struct.unpack_from(">i", data, i)
                if n <= 0 or i + 4 + n > len(data):
                    raise Crash(f"bundle element of {n} bytes at {i}")
                out += parse_osc(data[i + 4:i + 4 + n])
                i += 4 + n
            return out
        address, i = string(0)
        tags, i = string(i)
        args: list = []
        for t in tags[1:]:
            if t in "fi":
                args.append(struct.unpack_from(">f" if t == "f" else ">i", data, i)[0])
                i += 4
            elif t == "s":
                s, i = string(i)
                args.append(s)
            elif t == "b":
                (n,) = struct.unpack_from(">i", data, i)
                args.append(data[i + 4:i + 4 + n])
                i += 4 + n + (-n % 4)
            elif t in "TF":
                args.append(t == "T")
            else:
                raise Crash(f"OSC type tag {t!r}")
    except (ValueError, struct.error, UnicodeDecodeError) as e:
        raise Crash(f"malformed OSC ({e})") from None
    if not tags.startswith(",") or i != len(data) or len(data) % 4:
        raise Crash("malformed OSC (tags, length or padding)")
    return [(address, args)]


def check_vmc(datagrams: list[bytes]) -> int:
    """Invariants of VMC output: datagrams <= 1472 bytes, every float finite, poses as
    Root/Pos, 22 Bone/Pos (unit quaternions), T, OK. Returns the number of poses."""
    from rt.publishers.osc import MAX_DATAGRAM_BYTES
    from rt.publishers.vmc import BONE_NAMES

    msgs: list[tuple[str, list]] = []
    for d in datagrams:
        if len(d) > MAX_DATAGRAM_BYTES:
            raise Crash(f"a {len(d)}-byte VMC datagram")
        msgs += parse_osc(d)
    poses = 0
    while msgs:
        pose, msgs = msgs[:25], msgs[25:]
        addresses = [a for a, _ in pose]
        want = ["/VMC/Ext/Root/Pos", *["/VMC/Ext/Bone/Pos"] * len(BONE_NAMES), "/VMC/Ext/T",
                "/VMC/Ext/OK"]
        if addresses != want or [a[0] for _, a in pose[1:23]] != list(BONE_NAMES):
            raise Crash(f"VMC pose with messages {addresses[:4]}...")
        for address, args in pose:
            nums = [a for a in args if isinstance(a, float)]
            if not all(math.isfinite(v) for v in nums):
                raise Crash(f"non-finite number in {address}: {nums}")
        for _, args in pose[1:23]:
            if abs(math.hypot(*args[4:8]) - 1.0) > 1e-3:
                raise Crash(f"bone {args[0]} rotation {args[4:8]} is not a unit quaternion")
        poses += 1
    return poses


class _Capture:
    """A VMC transport that keeps the datagrams."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def sendto(self, data: bytes, address: tuple[str, int]) -> int:
        self.sent.append(bytes(data))
        return len(data)

    def close(self) -> None:
        pass


def weird_array(shape: tuple[int, ...]) -> st.SearchStrategy:
    """Arrays meant to be ``shape`` float32: any float64 values (NaN, inf, 1e300, 1e-300),
    other dtypes, other shapes."""
    return st.one_of(
        hnp.arrays(np.float64, shape, elements=st.floats()),
        hnp.arrays(np.float64, shape, elements=st.sampled_from(EDGE_FLOATS + [1e300, 1e-300])),
        hnp.arrays(st.sampled_from([np.float32, np.float16, np.int64, np.uint8, np.bool_]),
                   shape),
        hnp.arrays(np.float64, hnp.array_shapes(min_dims=0, max_dims=3, max_side=24)),
    )


@st.composite
def vmc_cases(draw: st.DrawFn) -> tuple[str, list[tuple]]:
    """A publisher mode and a sequence of events: skeleton frames (valid ones with absurd
    times and values, and field arrays of any shape, dtype and content), ticks at any time,
    and raw poses straight into pose_to_vmc."""
    t = st.integers(0, 2**63 - 1) | st.integers(10**12, 10**12 + 2 * 10**9)
    event = st.one_of(
        st.tuples(st.just("frame"), skeletons(capture_ns=t).map(
            lambda f: {"capture_ns": f.capture_ns, "positions": f.positions,
                       "rotations": f.rotations, "root_translation": f.root_translation}), t),
        st.tuples(st.just("frame"), st.fixed_dictionaries({
            "capture_ns": t | ANY_JSON, "positions": weird_array((m.NUM_JOINTS, 3)),
            "rotations": weird_array((m.NUM_JOINTS, 4)),
            "root_translation": weird_array((3,))}), t),
        st.tuples(st.just("tick"), t),
        st.tuples(st.just("pose"), weird_array((3,)), weird_array((m.NUM_JOINTS, 4)),
                  st.floats()),
    )
    return (draw(st.sampled_from(["interpolate", "extrapolate", "hold"])),
            draw(st.lists(event, min_size=1, max_size=8)))


class VmcSchema(Schema):
    name = "vmc.sender"
    what = "rt.publishers.vmc.VmcPublisher fed SkeletonFrames (NaN/inf/huge/wrong shapes)"

    def strategy(self) -> st.SearchStrategy:
        return vmc_cases()

    def check(self, case: tuple[str, list[tuple]]) -> str:
        from rt.publishers.osc import pack_bundles
        from rt.publishers.vmc import VmcPublisher, pose_to_vmc

        mode, events = case
        cap, logged = _Capture(), []
        now = [0]
        pub = VmcPublisher(("127.0.0.1", 39539), mode=mode, transport=cap,
                           clock=lambda: now[0], log=logged.append, start=False)
        refused = 0
        with np.errstate(all="ignore"):
            for ev in events:
                if ev[0] == "frame":
                    try:
                        frame = m.SkeletonFrame(frame_id=1, foot_contacts=np.zeros(4, bool),
                                                **ev[1])
                    except MessageError:
                        refused += 1  # never reaches the sender: the decoder refuses it
                        continue
                    now[0] = ev[2]
                    pub.send(frame)
                elif ev[0] == "tick":
                    now[0] = ev[1]
                    pub.tick()
                else:
                    try:
                        cap.sent += pack_bundles(pose_to_vmc(ev[1], ev[2], ev[3]))
                    except ValueError:
                        refused += 1
        pub.close()
        poses = check_vmc(cap.sent)
        errors = pub.stats["vmc_errors"]
        if errors and not logged:
            raise Crash("VMC errors counted but never logged")
        return ACCEPTED if poses else REJECTED


@st.composite
def osc_cases(draw: st.DrawFn) -> tuple[str, list]:
    from rt.publishers.osc import MAX_MESSAGE_BYTES

    address = draw(st.sampled_from(["/VMC/Ext/Bone/Pos", "/a", "", "x", "/\x00"])
                   | st.text(max_size=12) | st.just("/" + "a" * MAX_MESSAGE_BYTES))
    supported = st.one_of(st.floats(), st.sampled_from(EDGE_FLOATS), st.booleans(),
                          st.integers(-(2**40), 2**40), st.text(max_size=16),
                          st.binary(max_size=16), st.builds(np.float32, f32),
                          st.builds(np.float64, st.floats()),
                          st.builds(np.int64, st.integers(-(2**63), 2**63 - 1)),
                          st.just("s" * (MAX_MESSAGE_BYTES - 30)), st.just(b"b" * 2000))
    arg = supported | st.one_of(scalars(), st.lists(st.integers(), max_size=2))
    return address, draw(st.lists(arg, max_size=8))


class OscSchema(Schema):
    name = "vmc.osc"
    what = "rt.publishers.osc encode_message + pack_bundles on any address and arguments"

    def strategy(self) -> st.SearchStrategy:
        return osc_cases()

    def check(self, case: tuple[str, list]) -> str:
        from rt.publishers.osc import (
            MAX_DATAGRAM_BYTES,
            MAX_MESSAGE_BYTES,
            OscError,
            encode_message,
            pack_bundles,
        )

        address, args = case
        try:
            msg = encode_message(address, args)
        except OscError:
            return REJECTED
        if len(msg) > MAX_MESSAGE_BYTES:
            raise Crash(f"a {len(msg)}-byte OSC message was built")
        ((got_address, got),) = parse_osc(msg)
        if got_address != address or len(got) != len(args):
            raise Crash(f"OSC message decodes to {got_address!r} with {len(got)} arguments")
        for a, b in zip(args, got, strict=True):
            if isinstance(a, float | np.floating) and not isinstance(a, bool):
                if b != float(np.float32(a)):
                    raise Crash(f"float {a} decoded as {b}")
            elif (a if not isinstance(a, np.integer) else int(a)) != b:
                raise Crash(f"argument {short(a)} decoded as {short(b)}")
        try:
            datagrams = pack_bundles([msg])
        except OscError:
            return REJECTED  # fits UDP but not one unfragmented datagram
        if any(len(d) > MAX_DATAGRAM_BYTES for d in datagrams):
            raise Crash("a datagram over the limit")
        return ACCEPTED
