"""VMC output: a capture decoded by python-osc, the handedness conversion, FK round trip."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pythonosc.osc_bundle import OscBundle

from models.geometry import (
    quat_normalize,
    quat_to_matrix,
    unity_to_world_points,
)
from models.skeleton import CANONICAL, PARENTS, REST_PELVIS_HEIGHT, Skeleton
from rt.messages import SkeletonFrame
from rt.publishers.osc import MAX_DATAGRAM_BYTES
from rt.publishers.vmc import BONE_NAMES, VmcPublisher, parse_host_port, pose_to_vmc
from tests.rt.publishers.test_osc import type_tags

UNITY_HUMAN_BODY_BONES = {  # the subset of UnityEngine.HumanBodyBones a 22-joint body maps to
    "Hips", "LeftUpperLeg", "RightUpperLeg", "LeftLowerLeg", "RightLowerLeg", "LeftFoot",
    "RightFoot", "Spine", "Chest", "UpperChest", "Neck", "Head", "LeftShoulder",
    "RightShoulder", "LeftUpperArm", "RightUpperArm", "LeftLowerArm", "RightLowerArm",
    "LeftHand", "RightHand", "LeftToes", "RightToes",
}


def skeleton_frame(seed: int, capture_ns: int = 10**9, spread: float = 0.6) -> SkeletonFrame:
    rng = np.random.default_rng(seed)
    q = quat_normalize(np.array([1.0, 0, 0, 0]) + spread * rng.standard_normal((22, 4)))
    root = np.array([0.3, REST_PELVIS_HEIGHT, -0.2]) + 0.1 * rng.standard_normal(3)
    pos = CANONICAL.fk(quat_to_matrix(q), root)[0]
    return SkeletonFrame(frame_id=seed, capture_ns=capture_ns, positions=pos.astype(np.float32),
                         rotations=q.astype(np.float32), root_translation=root.astype(np.float32),
                         foot_contacts=np.zeros(4, bool))


def decode(datagrams: list[bytes]) -> list[tuple[str, str, list]]:
    """(address, type tags, params) of every message, in order."""
    out = []
    for d in datagrams:
        assert len(d) <= MAX_DATAGRAM_BYTES and OscBundle.dgram_is_bundle(d)
        for m in OscBundle(d):
            out.append((m.address, type_tags(m.dgram), m.params))
    return out


def received_positions(msgs: list[tuple[str, str, list]]) -> np.ndarray:
    """FK of the received local positions and rotations, in Unity's frame -> world (22, 3)."""
    root = next(p for a, _, p in msgs if a == "/VMC/Ext/Root/Pos")
    bones = {p[0]: p[1:] for a, _, p in msgs if a == "/VMC/Ext/Bone/Pos"}
    offsets = np.array([bones[n][0:3] for n in BONE_NAMES], np.float64)
    quats = np.array([[bones[n][6], *bones[n][3:6]] for n in BONE_NAMES])  # -> (w, x, y, z)
    unity = Skeleton(BONE_NAMES, PARENTS, offsets)
    hips = np.asarray(root[1:4]) + quat_to_matrix(np.array([root[7], *root[4:7]])) @ offsets[0]
    pos_unity = unity.fk(quat_to_matrix(quats), hips)[0]
    return unity_to_world_points(pos_unity)


def test_capture_addresses_bone_names_and_types() -> None:
    f = skeleton_frame(1)
    datagrams = []
    pub = VmcPublisher(("127.0.0.1", 39539), transport=FakeUdp(datagrams), start=False,
                       mode="hold")
    pub.send(f)
    pub.tick()
    msgs = decode(datagrams)
    assert len(datagrams) == 2  # 25 messages do not fit one 1472-byte datagram
    assert msgs[0][0] == "/VMC/Ext/Root/Pos" and msgs[0][1] == ",sfffffff"
    assert msgs[0][2][0] == "root"
    bones = [m for m in msgs if m[0] == "/VMC/Ext/Bone/Pos"]
    assert [b[2][0] for b in bones] == list(BONE_NAMES)
    assert set(BONE_NAMES) == UNITY_HUMAN_BODY_BONES
    assert all(b[1] == ",sfffffff" for b in bones)  # all numbers float32
    assert [m[0] for m in msgs[-2:]] == ["/VMC/Ext/T", "/VMC/Ext/OK"]
    assert msgs[-2][1] == ",f" and msgs[-1][1] == ",iiii" and msgs[-1][2][0] == 1
    np.testing.assert_allclose(received_positions(msgs), f.positions, atol=2e-5)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_fk_of_received_rotations_reproduces_the_skeleton_frame(seed: int) -> None:
    f = skeleton_frame(seed, spread=3.0)
    msgs = decode([d for d in _datagrams(f)])
    np.testing.assert_allclose(received_positions(msgs), f.positions, atol=5e-5)


def _datagrams(f: SkeletonFrame) -> list[bytes]:
    from rt.publishers.osc import pack_bundles

    return pack_bundles(pose_to_vmc(f.root_translation, f.rotations, 0.0))


def test_interpolates_at_the_receiver_rate() -> None:
    now = [0]
    datagrams: list[bytes] = []
    pub = VmcPublisher("127.0.0.1:39539", transport=FakeUdp(datagrams), start=False,
                       clock=lambda: now[0])
    a, b = skeleton_frame(1, 1_000_000_000), skeleton_frame(2, 1_050_000_000)
    now[0] = a.capture_ns + 30_000_000  # 30 ms pipeline latency
    pub.send(a)
    now[0] = b.capture_ns + 30_000_000
    pub.send(b)
    alphas = []
    for k in range(3):  # three 60 Hz ticks within one 20 fps period
        pose = pub.tick(b.capture_ns + 30_000_000 + 50_000_000 + round(k * 1e9 / 60))
        alphas.append(pose.alpha)
    # one period of delay: the first tick shows frame b exactly, later ones extrapolate a bit
    np.testing.assert_allclose(alphas, [1.0, 1 + 1 / 3, 1 + 2 / 3], atol=1e-6)
    pose = pub.tick(b.capture_ns + 30_000_000 + 25_000_000)  # half way between a and b
    assert pose.alpha == pytest.approx(0.5)
    np.testing.assert_allclose(pose.root, (a.root_translation + b.root_translation) / 2,
                               atol=1e-6)


def test_real_udp_socket_receives_frames() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    pub = VmcPublisher(rx.getsockname(), rate_hz=60.0)
    try:
        pub.send(skeleton_frame(3, time.monotonic_ns()))
        got = decode([rx.recv(2048) for _ in range(4)])
    finally:
        pub.close()
        rx.close()
    assert {"/VMC/Ext/Root/Pos", "/VMC/Ext/Bone/Pos", "/VMC/Ext/OK", "/VMC/Ext/T"} <= {
        m[0] for m in got}


def test_non_finite_pose_is_refused_and_counted() -> None:
    f = skeleton_frame(4)
    with pytest.raises(ValueError, match="non-finite left_hip"):
        q = np.array(f.rotations, np.float64)
        q[1] = np.nan
        pose_to_vmc(f.root_translation, q, 0.0)
    errors = []
    pub = VmcPublisher("127.0.0.1", transport=BrokenUdp(), start=False, log=errors.append)
    pub.send(f)
    pub.tick()
    assert pub.stats["vmc_errors"] == 1 and "Connection refused" in errors[0]


@pytest.mark.parametrize(("text", "want"), [
    ("127.0.0.1:39540", ("127.0.0.1", 39540)), ("localhost", ("localhost", 39539)),
    (":40000", ("127.0.0.1", 40000)), ("[::1]:39539", ("::1", 39539)),
])
def test_parse_host_port(text: str, want: tuple[str, int]) -> None:
    assert parse_host_port(text) == want


@pytest.mark.parametrize(("text", "match"), [
    ("127.0.0.1:port", "not a number"), ("127.0.0.1:70000", "1 to 65535"), ("", "empty"),
    ("::1:5", "brackets"), ("[::1", "IPv6"),
])
def test_parse_host_port_errors(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_host_port(text)


def test_unresolvable_host_is_named() -> None:
    with pytest.raises(ValueError, match="cannot be resolved"):
        VmcPublisher("no-such-host.invalid:39539", start=False)


class FakeUdp:
    def __init__(self, sink: list[bytes]) -> None:
        self.sink = sink

    def sendto(self, data: bytes, address: tuple[str, int]) -> int:
        self.sink.append(data)
        return len(data)

    def close(self) -> None:
        pass


class BrokenUdp(FakeUdp):
    def __init__(self) -> None:
        super().__init__([])

    def sendto(self, data: bytes, address: tuple[str, int]) -> int:
        raise ConnectionRefusedError(111, "Connection refused")
