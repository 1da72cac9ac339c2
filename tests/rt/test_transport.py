"""rt.transport: newest-wins drains with drop counts, rejects, bind policy, CURVE."""

from __future__ import annotations

import time

import numpy as np
import pytest
import zmq

from rt.messages import encode
from rt.transport import (
    CurveKeys,
    Inlet,
    Outlet,
    TransportError,
    check_bind,
    ipc_endpoint,
    is_loopback,
    open_socket,
    start_authenticator,
)
from tests.rt.doubles import box_frame


@pytest.fixture
def ctx():
    c = zmq.Context()
    yield c
    c.destroy(linger=0)  # closes sockets a failed test left open


def _pair(ctx, run_dir, policy, hwm=1000, curve=None, client_curve=None):
    ep = ipc_endpoint(run_dir, "s")
    pub = open_socket(ctx, zmq.PUB, ep, bind=True, curve=curve, hwm=hwm)
    sub = open_socket(ctx, zmq.SUB, ep, bind=False, curve=client_curve or curve, hwm=hwm)
    time.sleep(0.2)  # let the subscription reach the publisher
    return Outlet("s", pub), Inlet("s", sub, policy)


def _wait(inlet: Inlet, timeout=2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = inlet.receive()
        if got:
            return got
        time.sleep(0.01)
    return []


def test_latest_drains_to_newest_and_counts_drops(ctx, run_dir) -> None:
    out, inlet = _pair(ctx, run_dir, "latest")
    for i in range(10):
        out.send(box_frame(i))
    time.sleep(0.2)
    got = inlet.receive()
    assert [m.frame_id for m in got] == [9]
    assert inlet.dropped == 9 and inlet.received == 1
    for s in (out.sock, inlet.sock):
        s.close(0)


def test_all_delivers_in_order(ctx, run_dir) -> None:
    out, inlet = _pair(ctx, run_dir, "all")
    for i in range(10):
        out.send(box_frame(i))
    time.sleep(0.2)
    assert [m.frame_id for m in inlet.receive()] == list(range(10))
    assert inlet.dropped == 0
    for s in (out.sock, inlet.sock):
        s.close(0)


def test_bad_messages_are_rejected_counted_and_skipped(ctx, run_dir) -> None:
    out, inlet = _pair(ctx, run_dir, "all")
    out.sock.send_multipart([b"\xc1not msgpack"])
    huge = encode(box_frame(1))
    out.sock.send_multipart([huge[0], b"x" * 10])  # an extra part nobody declared
    out.sock.send(b"\x00" * (5 << 20))  # over the header size limit
    out.send(box_frame(7))
    time.sleep(0.3)
    got = inlet.receive()
    assert [m.frame_id for m in got] == [7]
    assert inlet.rejected == 3
    assert "limit" in inlet.last_error
    for s in (out.sock, inlet.sock):
        s.close(0)


def test_latest_falls_back_when_the_newest_is_bad(ctx, run_dir) -> None:
    out, inlet = _pair(ctx, run_dir, "latest")
    out.send(box_frame(1))
    out.send(box_frame(2))
    out.sock.send(b"garbage")
    time.sleep(0.2)
    assert [m.frame_id for m in inlet.receive()] == [2]
    assert inlet.rejected == 1 and inlet.dropped == 1
    for s in (out.sock, inlet.sock):
        s.close(0)


@pytest.mark.parametrize("ep,ok", [
    ("ipc:///tmp/x.sock", True), ("tcp://127.0.0.1:5000", True), ("tcp://localhost:1", True),
    ("tcp://[::1]:5000", True), ("tcp://0.0.0.0:5000", False), ("tcp://*:5000", False),
    ("tcp://192.168.1.4:5000", False), ("tcp://eth0:5000", False)])
def test_bind_is_loopback_only_unless_allowed(ep: str, ok: bool) -> None:
    assert is_loopback(ep) is ok
    if ok:
        check_bind(ep, allow_remote=False)
    else:
        with pytest.raises(TransportError, match="allow-remote"):
            check_bind(ep, allow_remote=False)
        with pytest.raises(TransportError, match="without CURVE"):
            check_bind(ep, allow_remote=True, curve=False)
        check_bind(ep, allow_remote=True)


def test_unknown_scheme_is_an_error() -> None:
    with pytest.raises(TransportError, match="expected ipc"):
        is_loopback("udp://127.0.0.1:5")


def test_curve_keys_round_trip(tmp_path) -> None:
    keys = CurveKeys.load_or_create(tmp_path)
    assert CurveKeys.load(tmp_path) == keys
    assert (tmp_path / "curve_keys.toml").stat().st_mode & 0o077 == 0
    with pytest.raises(TransportError, match="40-character"):
        CurveKeys.from_dict({**keys.to_dict(), "client_public": "short"})


def _tcp_pair(ctx, server_keys, client_keys, auth_keys):
    auth = start_authenticator(ctx, auth_keys)
    pub = open_socket(ctx, zmq.PUB, "tcp://127.0.0.1:0", bind=True, curve=server_keys)
    # zmq picked a port: read it back
    ep = pub.getsockopt_string(zmq.LAST_ENDPOINT)
    sub = open_socket(ctx, zmq.SUB, ep, bind=False, curve=client_keys)
    return auth, Outlet("s", pub), Inlet("s", sub, "all")


def _pump(out, inlet, seconds=1.0):
    got = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not got:
        out.send(box_frame(5))
        time.sleep(0.05)
        got = inlet.receive()
    return got


def test_curve_on_loopback_delivers_with_the_right_keys(ctx) -> None:
    keys = CurveKeys.generate()
    auth, out, inlet = _tcp_pair(ctx, keys, keys, keys)
    got = _pump(out, inlet, 3.0)
    assert got and got[0].frame_id == 5
    np.testing.assert_array_equal(got[0].corners, box_frame(5).corners)
    out.sock.close(0), inlet.sock.close(0), auth.stop()


def test_curve_refuses_an_unknown_client_key(ctx) -> None:
    keys = CurveKeys.generate()
    stranger = CurveKeys.generate()
    other = CurveKeys(keys.server_public, keys.server_secret, stranger.client_public,
                      stranger.client_secret)  # knows the server key, but is not admitted
    auth, out, inlet = _tcp_pair(ctx, keys, other, keys)
    assert _pump(out, inlet, 0.6) == []
    out.sock.close(0), inlet.sock.close(0), auth.stop()


def test_curve_client_with_a_wrong_server_key_gets_nothing(ctx) -> None:
    keys = CurveKeys.generate()
    wrong = CurveKeys(CurveKeys.generate().server_public, keys.server_secret,
                      keys.client_public, keys.client_secret)
    auth, out, inlet = _tcp_pair(ctx, keys, wrong, keys)
    assert _pump(out, inlet, 0.6) == []
    out.sock.close(0), inlet.sock.close(0), auth.stop()


def test_an_xpub_outlet_encodes_only_for_subscribers(ctx, run_dir, monkeypatch) -> None:
    import rt.transport as transport

    encoded = []
    monkeypatch.setattr(transport, "encode", lambda m: encoded.append(m) or encode(m))
    ep = ipc_endpoint(run_dir, "x")
    out = Outlet("x", open_socket(ctx, zmq.XPUB, ep, bind=True))
    out.send(box_frame(0))  # nobody subscribes: not even encoded
    assert (out.sent, out.unsubscribed, encoded) == (0, 1, [])
    inlet = Inlet("x", open_socket(ctx, zmq.SUB, ep, bind=False), "all")
    deadline = time.monotonic() + 5.0
    while not out.wanted() and time.monotonic() < deadline:
        time.sleep(0.01)
    out.send(box_frame(1))
    assert [m.frame_id for m in _wait(inlet)] == [1] and out.sent == 1
    inlet.sock.close(0)  # the last subscriber leaves: sends stop again
    deadline = time.monotonic() + 5.0
    while out.wanted() and time.monotonic() < deadline:
        time.sleep(0.01)
    out.send(box_frame(2))
    assert out.sent == 1 and out.unsubscribed == 2 and len(encoded) == 1
    out.sock.close(0)
