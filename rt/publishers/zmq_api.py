"""The ZeroMQ PUB API for custom clients: the skeleton stream as versioned msgpack maps.

Endpoint: ``--api tcp://127.0.0.1:5599`` (any ZeroMQ endpoint; binding a non-loopback address
needs ``--allow-remote`` and ``--curve-keys DIR``: the socket is then a CURVE server and a
client sets ``curve_serverkey`` to ``server_public`` and its key pair to ``client_*`` from
``DIR/curve_keys.toml``). Clients connect a SUB socket and subscribe to ``skeleton``. Each
message has two frames: the topic ``b"skeleton"`` and a msgpack map (schema version
:data:`API_VERSION`; no pickle, plain lists so any language's msgpack reads it):

==================  ======================================================================
key                 value
==================  ======================================================================
``v``               int, schema version (1). A breaking change bumps it; keys may be
                    *added* within a version, so clients ignore keys they do not know.
``type``            ``"skeleton"``
``frame_id``        int, the capture frame the pose answers
``capture_ns``      int, ``time.monotonic_ns()`` on the capturing host when it was filmed
``latency_ms``      float, capture to publication on this host
``joints``          22 str, the canonical joint names (HumanML3D order, models/skeleton.py)
``positions``       22 x [x, y, z] float, world metres
``rotations``       22 x [w, x, y, z] float, LOCAL (parent-relative) unit quaternions about the
                    T-pose rest pose; identity everywhere = T-pose
``root``            [x, y, z] float, pelvis position, world metres
``foot_contacts``   4 bool: left ankle, left foot, right ankle, right foot
==================  ======================================================================

World frame: right-handed, metres, +Y up, origin on the ground board, the character faces +Z
with its left at +X. Publication never blocks: a slow client loses frames (ZeroMQ's high-water
mark), the pipeline does not wait.
"""

from __future__ import annotations

import time
from typing import Any

import msgpack
import numpy as np
import zmq

from models.skeleton import JOINT_NAMES
from rt.messages import SkeletonFrame
from rt.transport import CurveKeys, open_socket

API_VERSION = 1
TOPIC = b"skeleton"
DEFAULT_ENDPOINT = "tcp://127.0.0.1:5599"
#: Largest message body a client decodes (a version-1 frame is ~2.5 KB; keys may be added).
MAX_API_BYTES = 64 << 10
HWM = 20  # one second of frames queued per client at most: stale poses are worthless


def skeleton_to_api(msg: SkeletonFrame, now_ns: int | None = None) -> dict[str, Any]:
    """The version-1 API map of one frame (module docstring)."""
    now = time.monotonic_ns() if now_ns is None else now_ns
    return {
        "v": API_VERSION, "type": "skeleton", "frame_id": int(msg.frame_id),
        "capture_ns": int(msg.capture_ns),
        "latency_ms": round((now - msg.capture_ns) / 1e6, 3),
        "joints": list(JOINT_NAMES),
        "positions": np.asarray(msg.positions, np.float64).round(6).tolist(),
        "rotations": np.asarray(msg.rotations, np.float64).round(7).tolist(),
        "root": np.asarray(msg.root_translation, np.float64).round(6).tolist(),
        "foot_contacts": [bool(c) for c in msg.foot_contacts],
    }


def encode_api(msg: SkeletonFrame, now_ns: int | None = None) -> list[bytes]:
    """The two ZeroMQ frames of one published message."""
    return [TOPIC, msgpack.packb(skeleton_to_api(msg, now_ns), use_bin_type=True)]


def decode_api(frames: list[bytes]) -> dict[str, Any]:
    """Parse a message (for clients and tests); ValueError on another version or topic, a
    body over :data:`MAX_API_BYTES` or malformed msgpack."""
    if len(frames) != 2 or frames[0] != TOPIC:
        raise ValueError(f"expected [b'skeleton', body], got {len(frames)} frames")
    size = memoryview(frames[1]).nbytes
    if size > MAX_API_BYTES:
        raise ValueError(f"API message of {size} bytes; the limit is {MAX_API_BYTES}")
    try:
        body = msgpack.unpackb(frames[1], raw=False, max_ext_len=0, max_bin_len=0,
                               max_map_len=256, max_array_len=256)
    except (ValueError, TypeError, msgpack.UnpackException) as e:  # msgpack raises a zoo
        raise ValueError(f"malformed API message ({type(e).__name__}: {e})") from None
    version = body.get("v") if isinstance(body, dict) else None
    if type(version) is not int or version != API_VERSION:
        raise ValueError(f"API schema version {version!r}; this client reads {API_VERSION}")
    return body


class ZmqApiPublisher:
    """Publisher (``send``/``close``): binds a PUB socket and publishes every frame."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, allow_remote: bool = False,
                 context: zmq.Context | None = None, curve: CurveKeys | None = None) -> None:
        self.ctx = context or zmq.Context.instance()
        self.sock = open_socket(self.ctx, zmq.PUB, endpoint, bind=True, curve=curve,
                                allow_remote=allow_remote, hwm=HWM)
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.sent = 0

    def send(self, msg: SkeletonFrame) -> None:
        try:
            self.sock.send_multipart(encode_api(msg), flags=zmq.NOBLOCK)
            self.sent += 1
        except zmq.Again:  # only with a full queue on every peer; PUB normally drops itself
            pass

    def close(self) -> None:
        self.sock.close(0)
