"""VMC protocol output (OSC over UDP) for game engines: Unity, Unreal, Blender, Godot, VSeeFace.

What is sent, every 1/``rate_hz`` s (default 60 Hz, the receivers' usual rate), to HOST:PORT
(default 127.0.0.1:39539, the VMC receivers' default port):

* ``/VMC/Ext/Root/Pos`` ``s"root" f px f py f pz f qx f qy f qz f qw``: the avatar root on the
  ground under the pelvis ``(x, 0, z)``, identity rotation;
* ``/VMC/Ext/Bone/Pos`` ``s name f px f py f pz f qx f qy f qz f qw`` for each of the 22
  canonical joints under its Unity ``HumanBodyBones`` name (:data:`UNITY_BONES`): the bone's
  LOCAL position (its rest offset from the parent; for ``Hips``, ``(0, pelvis height, 0)``
  from the root) and LOCAL rotation relative to the T-pose (identity = T-pose: the canonical
  rest pose is a T-pose, the convention of VRM-normalised avatars);
* ``/VMC/Ext/T`` ``f seconds`` since the publisher started, and ``/VMC/Ext/OK``
  ``i 1 i 3 i 0 i 1`` (loaded, calibrated, normal calibration mode, tracking good).

Numbers are float32 (``f``), quaternions in Unity's (x, y, z, w) order; the only integers are
those of ``/VMC/Ext/OK``, which the protocol defines as int. One frame goes out as bundles of
at most :data:`rt.publishers.osc.MAX_DATAGRAM_BYTES` (1472) bytes (two for a whole skeleton),
the first starting with Root/Pos, the last ending with T and OK.

Frames: the canonical skeleton is right-handed (+Y up, facing +Z, left at +X); Unity is
left-handed (+Y up, +Z forward, +X right). Both face +Z, so the conversion is the mirror of X:
positions ``(x, y, z) -> (-x, y, z)`` and quaternions ``(w, x, y, z) -> (w, x, -y, -z)``
(:func:`models.geometry.world_to_unity_points` / ``world_to_unity_quat``, derived there). The
mirror keeps the sides: the left hip (world +X) lands at Unity -X, which is a Unity avatar's
left. Poses come from :class:`rt.publishers.pose_clock.PoseClock` (interpolated between the 20
fps frames by default, one frame period = 50 ms of added latency; see there).
"""

from __future__ import annotations

import ipaddress
import socket
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from models.geometry import world_to_unity_points, world_to_unity_quat
from models.skeleton import CANONICAL, JOINT_NAMES, NUM_JOINTS
from rt.messages import SkeletonFrame
from rt.publishers.osc import MAX_DATAGRAM_BYTES, encode_message, pack_bundles
from rt.publishers.pose_clock import Pose, PoseClock

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 39539  # VMC receivers' (Virtual Motion Capture, EVMC4U, VSeeFace) default
DEFAULT_RATE_HZ = 60.0

#: Unity HumanBodyBones name of each canonical joint (the bone that starts at the joint).
UNITY_BONES: dict[str, str] = {
    "pelvis": "Hips", "left_hip": "LeftUpperLeg", "right_hip": "RightUpperLeg",
    "spine1": "Spine", "left_knee": "LeftLowerLeg", "right_knee": "RightLowerLeg",
    "spine2": "Chest", "left_ankle": "LeftFoot", "right_ankle": "RightFoot",
    "spine3": "UpperChest", "left_foot": "LeftToes", "right_foot": "RightToes", "neck": "Neck",
    "left_collar": "LeftShoulder", "right_collar": "RightShoulder", "head": "Head",
    "left_shoulder": "LeftUpperArm", "right_shoulder": "RightUpperArm",
    "left_elbow": "LeftLowerArm", "right_elbow": "RightLowerArm", "left_wrist": "LeftHand",
    "right_wrist": "RightHand",
}  # fmt: skip
BONE_NAMES: tuple[str, ...] = tuple(UNITY_BONES[j] for j in JOINT_NAMES)
#: (22, 3) bone local positions in Unity's frame (rest offsets, mirrored).
_UNITY_OFFSETS = world_to_unity_points(CANONICAL.offsets)
OK_ARGS = (1, 3, 0, 1)  # loaded, calibration state (3 = calibrated), mode (0 = normal), tracking


class Transport(Protocol):
    def sendto(self, data: bytes, address: tuple[str, int]) -> int: ...

    def close(self) -> None: ...


def parse_host_port(text: str, default_host: str = DEFAULT_HOST,
                    default_port: int = DEFAULT_PORT) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST``, ``:PORT`` or ``[IPv6]:PORT`` -> (host, port); ValueError naming
    what is wrong."""
    s = text.strip()
    if not s:
        raise ValueError("empty address: expected HOST:PORT, e.g. 127.0.0.1:39539")
    if s.startswith("["):
        host, sep, rest = s[1:].partition("]")
        if not sep or (rest and not rest.startswith(":")):
            raise ValueError(f"{text!r}: expected [IPv6]:PORT")
        port_text = rest[1:]
    elif s.count(":") > 1:
        raise ValueError(f"{text!r}: write an IPv6 address in brackets, [::1]:39539")
    else:
        host, _, port_text = s.partition(":")
    host = host or default_host
    if not port_text:
        return host, default_port
    if not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"{text!r}: port {port_text!r} is not a number from 1 to 65535")
    return host, int(port_text)


def _udp_socket(family: int, host: str) -> socket.socket:
    """A UDP socket for sending to ``host``; bound to the loopback address when the receiver
    is on this machine, so it never listens on an outside interface (an unbound socket would
    get 0.0.0.0:<port> at its first send)."""
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        if ipaddress.ip_address(host).is_loopback:
            sock.bind((host, 0))
    except ValueError:
        pass  # not an address literal (getaddrinfo gave one, so this is unreachable)
    return sock


def pose_to_vmc(root: np.ndarray, rotations: np.ndarray, t_s: float) -> list[bytes]:
    """OSC messages of one pose (module docstring). root (3,) world m, rotations (22, 4) local
    (w, x, y, z), world frame; ValueError if any number is not finite."""
    root = np.asarray(root, np.float64)
    rot = np.asarray(rotations, np.float64)
    if root.shape != (3,) or rot.shape != (NUM_JOINTS, 4):
        raise ValueError(f"VMC pose: root {root.shape}, rotations {rot.shape}; expected (3,), "
                         f"({NUM_JOINTS}, 4)")
    bad = np.flatnonzero(~np.isfinite(rot).all(axis=1))
    if not np.isfinite(root).all() or bad.size:
        where = "root" if not np.isfinite(root).all() else JOINT_NAMES[int(bad[0])]
        raise ValueError(f"VMC pose: non-finite {where} (frame skipped)")
    # Normalise with the largest component scaled to 1 first: np.linalg.norm of a finite
    # (22, 4) row of 1e200 overflows to inf (and would send a zero quaternion).
    scale = np.abs(rot).max(axis=1, keepdims=True)
    zero = np.flatnonzero(scale[:, 0] == 0)
    if zero.size:
        raise ValueError(f"VMC pose: {JOINT_NAMES[int(zero[0])]} rotation is the zero "
                         "quaternion (frame skipped)")
    rot = rot / scale
    pos = world_to_unity_points(root)
    q = world_to_unity_quat(rot / np.linalg.norm(rot, axis=1, keepdims=True))
    q = q[:, [1, 2, 3, 0]].astype(np.float32)  # Unity order (x, y, z, w)
    local = _UNITY_OFFSETS.astype(np.float32).copy()
    local[0] = (0.0, pos[1], 0.0)  # Hips: height above the root
    msgs = [encode_message("/VMC/Ext/Root/Pos", ["root", np.float32(pos[0]), np.float32(0.0),
                                                 np.float32(pos[2]), *np.float32([0, 0, 0, 1])])]
    for j, name in enumerate(BONE_NAMES):
        msgs.append(encode_message("/VMC/Ext/Bone/Pos", [name, *local[j], *q[j]]))
    msgs.append(encode_message("/VMC/Ext/T", [np.float32(t_s)]))
    msgs.append(encode_message("/VMC/Ext/OK", list(OK_ARGS)))
    return msgs


class VmcPublisher:
    """Publisher (``send``/``close``): frames into a :class:`PoseClock`, a sender thread
    sending the clock's pose every 1/``rate_hz`` s as VMC datagrams."""

    def __init__(self, address: str | tuple[str, int] = (DEFAULT_HOST, DEFAULT_PORT),
                 rate_hz: float = DEFAULT_RATE_HZ, mode: str = "interpolate",
                 transport: Transport | None = None,
                 clock: Callable[[], int] = time.monotonic_ns,
                 log: Callable[[str], None] | None = None, start: bool = True) -> None:
        host, port = parse_host_port(address) if isinstance(address, str) else address
        if not 1.0 <= rate_hz <= 240.0:
            raise ValueError(f"VMC rate {rate_hz} Hz: expected 1 to 240")
        try:
            info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except socket.gaierror as e:
            raise ValueError(f"VMC host {host!r} cannot be resolved: {e}") from None
        self.address = info[4][:2]
        self.transport = transport or _udp_socket(info[0], self.address[0])
        self.pose_clock = PoseClock(mode)
        self.period_ns = int(1e9 / rate_hz)
        self.clock = clock
        self.log = log or (lambda _text: None)
        self.t0 = clock()
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.stats = {"vmc_datagrams": 0, "vmc_poses": 0, "vmc_errors": 0}
        self.thread: threading.Thread | None = None
        if start:
            self.thread = threading.Thread(target=self._loop, name="vmc-sender", daemon=True)
            self.thread.start()

    def send(self, msg: SkeletonFrame) -> None:
        with self.lock:
            self.pose_clock.push(msg, self.clock())

    def tick(self, now_ns: int | None = None) -> Pose | None:
        """Send the pose for ``now_ns`` (default the clock's now); returns it."""
        now = self.clock() if now_ns is None else now_ns
        with self.lock:
            pose = self.pose_clock.sample(now)
        if pose is None:
            return None
        try:
            msgs = pose_to_vmc(pose.root, pose.rotations, (now - self.t0) / 1e9)
            for d in pack_bundles(msgs, MAX_DATAGRAM_BYTES):
                self.transport.sendto(d, self.address)
                self.stats["vmc_datagrams"] += 1
            self.stats["vmc_poses"] += 1
        except (OSError, ValueError) as e:  # a receiver not listening must not stop the graph
            self.stats["vmc_errors"] += 1
            if self.stats["vmc_errors"] in (1, 10, 100, 1000):
                self.log(f"vmc: {type(e).__name__}: {e} ({self.stats['vmc_errors']} errors)")
        return pose

    def _loop(self) -> None:
        next_ns = self.clock()
        while not self.stop.is_set():
            wait = (next_ns - self.clock()) / 1e9
            if wait > 0 and self.stop.wait(wait):
                break
            self.tick()
            next_ns += self.period_ns
            if self.clock() - next_ns > 5 * self.period_ns:  # fell far behind: resync
                next_ns = self.clock()

    def close(self) -> None:
        self.stop.set()
        if self.thread is not None:
            self.thread.join(timeout=1.0)
        self.transport.close()
