"""The server thread and its flags: addresses, loopback-only by default, a busy port, the
ZeroMQ subscriptions of a running server, the self-signed HTTPS option, CLI errors."""

from __future__ import annotations

import json
import socket
import ssl
import stat
import time
from pathlib import Path

import pytest
import zmq

from rt.cli import build_parser, main
from rt.messages import encode
from rt.web.launch import WebError, WebServer, parse_web_address
from rt.web.tls import ensure_certificate

from .conftest import skeleton, video


def test_web_addresses() -> None:
    assert parse_web_address("8080") == ("127.0.0.1", 8080)
    assert parse_web_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_web_address("[::1]:8081") == ("::1", 8081)
    for bad in ("http", "host:", "70000", "a:b"):
        with pytest.raises(WebError, match="--web"):
            parse_web_address(bad)


def test_other_hosts_need_allow_remote() -> None:
    with pytest.raises(WebError, match="--allow-remote"):
        WebServer("0.0.0.0", 0)
    WebServer("0.0.0.0", 0, allow_remote=True).stop()  # allowed (not started)


def _get(url: str, path: str, token: str | None = None, tls: bool = False) -> tuple[int, bytes]:
    import urllib.error
    import urllib.request

    req = urllib.request.Request(url + path, headers={"X-Dancingbox-Token": token} if token
                                 else {})
    ctx = ssl._create_unverified_context() if tls else None  # self-signed on purpose
    try:
        with urllib.request.urlopen(req, timeout=5, context=ctx) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def test_running_server_follows_the_graphs_streams(short_dir: Path) -> None:
    ctx = zmq.Context()
    pubs = {s: ctx.socket(zmq.XPUB) for s in ("video", "skeleton")}  # XPUB: hears subscribers
    endpoints = {s: f"ipc://{short_dir}/{s}.sock" for s in pubs}
    for s, sock in pubs.items():
        sock.bind(endpoints[s])
    server = WebServer("127.0.0.1", 0, names=["head"])
    server.start()
    try:
        base = f"http://127.0.0.1:{server.port}"
        assert server.url == f"{base}/?token={server.token}" and len(server.token) >= 20
        assert _get(base, "/")[0] == 200
        server.connect(endpoints, f"ipc://{short_dir}/control-in.sock")
        for sock in pubs.values():
            assert sock.poll(15000) and sock.recv()[:1] == b"\x01"  # the server subscribed
        for i in range(3):
            pubs["video"].send_multipart(encode(video(i, 64, 48)))
            pubs["skeleton"].send_multipart(encode(skeleton(i)))
            time.sleep(0.05)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            st = json.loads(_get(base, "/api/state", server.token)[1])["stats"]
            if st["skeleton_frames"] == 3:
                break
            time.sleep(0.1)
        assert st["skeleton_frames"] == 3 and st["fps"]["video"] > 0
        assert _get(base, "/api/state", "nope")[0] == 403
    finally:
        server.stop()
        for sock in pubs.values():
            sock.close(0)
        ctx.destroy(linger=0)
    assert not server.thread.is_alive() and server.tmp is None


def test_a_busy_port_fails_at_start() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(WebError, match="cannot listen"):
            WebServer("127.0.0.1", port).start()


def test_https_with_a_self_signed_certificate(tmp_path: Path) -> None:
    from cryptography import x509

    cert, key = ensure_certificate(tmp_path / "tls", ["192.168.1.20"])
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "tls").stat().st_mode) == 0o700
    c = x509.load_pem_x509_certificate(cert.read_bytes())
    sans = c.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {str(a) for a in sans.get_values_for_type(x509.IPAddress)} >= {"127.0.0.1",
                                                                        "192.168.1.20"}
    assert "localhost" in sans.get_values_for_type(x509.DNSName)
    assert ensure_certificate(tmp_path / "tls") == (cert, key)  # reused, not remade
    server = WebServer("127.0.0.1", 0, https=str(tmp_path / "tls"))
    server.start()
    try:
        assert server.url.startswith("https://127.0.0.1:")
        assert _get(f"https://127.0.0.1:{server.port}", "/", tls=True)[0] == 200
    finally:
        server.stop()


def test_cli_flags_and_their_errors(capsys: pytest.CaptureFixture[str]) -> None:
    p = build_parser()
    args = p.parse_args(["live", "--web", "8080", "--https"])
    assert args.web == "8080" and args.https == ""
    assert p.parse_args(["demo", "--web", "127.0.0.1:9000"]).web == "127.0.0.1:9000"
    assert p.parse_args(["live"]).web is None
    assert main(["live", "--source", "webrtc", "--quiet"]) == 2
    assert "--web" in capsys.readouterr().err
    assert main(["live", "--https", "--quiet"]) == 2
    assert "--https needs --web" in capsys.readouterr().err
    assert main(["live", "--web", "0.0.0.0:0", "--quiet"]) == 2
    assert "--allow-remote" in capsys.readouterr().err


def test_camera_mode_swaps_the_capture_stage_for_the_relay() -> None:
    from rt.config import GraphConfig
    from rt.graph import standard_stages

    stages = standard_stages({"source": "webrtc"}, camera=None, part_names=[], generator=False)
    server = WebServer(source="webrtc")
    try:
        swapped = server.adapt_stages(stages)
        cap = next(s for s in swapped if s.name == "capture")
        assert cap.kind == "rt.web.relay_stage:RelayCaptureWorker"
        assert cap.params == {"endpoint": f"ipc://{server.tmp}/camera.sock"}
        producer, inputs = GraphConfig(stages=swapped).wiring()
        assert producer["video"] == "capture" and "video" in inputs["track"]
        assert [s.name for s in swapped] == [s.name for s in stages]
        assert WebServer(source="synthetic").adapt_stages(stages) == stages
    finally:
        server.stop()
    assert not server.tmp.exists()
