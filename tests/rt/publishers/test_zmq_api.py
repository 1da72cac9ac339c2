"""The ZeroMQ PUB API: schema v1, loopback-only binding, and the README's example client."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq

from models.skeleton import JOINT_NAMES
from rt.publishers.zmq_api import API_VERSION, ZmqApiPublisher, decode_api, encode_api
from rt.transport import CurveKeys, TransportError
from tests.rt.publishers.test_vmc import skeleton_frame

ROOT = Path(__file__).resolve().parents[3]


def test_schema_v1_round_trip() -> None:
    f = skeleton_frame(5, capture_ns=2_000_000_000)
    body = decode_api(encode_api(f, now_ns=2_040_000_000))
    assert body["v"] == API_VERSION == 1 and body["type"] == "skeleton"
    assert body["frame_id"] == 5 and body["capture_ns"] == 2_000_000_000
    assert body["latency_ms"] == pytest.approx(40.0)
    assert body["joints"] == list(JOINT_NAMES)
    np.testing.assert_allclose(body["positions"], f.positions, atol=1e-5)
    np.testing.assert_allclose(body["rotations"], f.rotations, atol=1e-6)
    np.testing.assert_allclose(body["root"], f.root_translation, atol=1e-5)
    assert body["foot_contacts"] == [False] * 4
    assert all(type(x) is float for x in body["positions"][3])  # plain lists, no numpy


def test_other_versions_are_refused() -> None:
    body = msgpack.packb({"v": 2, "type": "skeleton"})
    with pytest.raises(ValueError, match="version 2"):
        decode_api([b"skeleton", body])


def test_remote_bind_needs_allow_remote() -> None:
    with pytest.raises(TransportError, match="allow-remote"):
        ZmqApiPublisher("tcp://0.0.0.0:5599")


def test_remote_bind_needs_curve_keys() -> None:
    with pytest.raises(TransportError, match="without CURVE"):
        ZmqApiPublisher("tcp://0.0.0.0:5599", allow_remote=True)


def _first_frame(pub: ZmqApiPublisher, sub: zmq.Socket, tries: int = 60) -> dict | None:
    for i in range(tries):  # ZeroMQ's slow joiner: send until the subscription is seen
        pub.send(skeleton_frame(i, time.monotonic_ns()))
        if sub.poll(20):
            return decode_api(sub.recv_multipart())
    return None


def test_a_curve_api_serves_only_clients_with_the_keys() -> None:
    keys = CurveKeys.generate()
    pub = ZmqApiPublisher("tcp://127.0.0.1:*", curve=keys)
    ctx = zmq.Context.instance()
    good, plain = ctx.socket(zmq.SUB), ctx.socket(zmq.SUB)
    good.curve_secretkey, good.curve_publickey = keys.client_secret, keys.client_public
    good.curve_serverkey = keys.server_public
    try:
        for s in (good, plain):
            s.setsockopt(zmq.SUBSCRIBE, b"skeleton")
            s.connect(pub.endpoint)
        got = _first_frame(pub, good)
        assert got is not None and got["type"] == "skeleton"
        assert _first_frame(pub, plain, tries=10) is None  # no keys: nothing, ever
    finally:
        good.close(0)
        plain.close(0)
        pub.close()


def test_subscriber_receives_frames() -> None:
    pub = ZmqApiPublisher("tcp://127.0.0.1:*")
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.connect(pub.endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, b"skeleton")
    try:
        got = None
        for i in range(100):  # ZeroMQ's slow joiner: send until the subscription is seen
            pub.send(skeleton_frame(i, time.monotonic_ns()))
            if sub.poll(20):
                got = decode_api(sub.recv_multipart())
                break
        assert got is not None and got["type"] == "skeleton"
    finally:
        sub.close(0)
        pub.close()


def readme_client() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"<!-- api-client -->\s*```python\n(.*?)```", text, re.S)
    assert m, "README.md lost its ZeroMQ API example client"
    return m.group(1)


def test_readme_example_client_prints_joint_positions(tmp_path) -> None:
    code = readme_client()
    assert len(code.splitlines()) <= 35
    script = tmp_path / "client.py"
    script.write_text(code)
    pub = ZmqApiPublisher("tcp://127.0.0.1:*")
    stop = threading.Event()

    def feed() -> None:
        i = 0
        while not stop.is_set():
            pub.send(skeleton_frame(i, time.monotonic_ns()))
            i += 1
            time.sleep(0.02)

    t = threading.Thread(target=feed, daemon=True)
    t.start()
    try:
        r = subprocess.run([sys.executable, str(script), pub.endpoint, "3"], capture_output=True,
                           text=True, timeout=30)
    finally:
        stop.set()
        t.join(2)
        pub.close()
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 3
    assert re.match(r"frame \d+ \(\d+ ms\): head \(-?\d+\.\d{3}, -?\d+\.\d{3}, -?\d+\.\d{3}\)",
                    lines[0]), lines[0]
    assert "left_wrist" in lines[0] and "right_wrist" in lines[0]
