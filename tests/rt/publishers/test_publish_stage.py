"""The publish stage with VMC and the ZeroMQ API on, and their command-line flags."""

from __future__ import annotations

import socket
import time

import pytest
import zmq

from rt.cli import build_parser
from rt.config import ConfigError, StageConfig
from rt.graph import graph_config
from rt.publishers.osc import MAX_DATAGRAM_BYTES
from rt.publishers.zmq_api import decode_api
from rt.stages.publish_stage import PublishWorker
from rt.transport import TransportError
from rt.worker import WorkerContext
from tests.rt.publishers.test_vmc import decode, skeleton_frame


def test_publish_stage_sends_vmc_and_api(tmp_path) -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    host, port = rx.getsockname()
    w = PublishWorker(vmc=f"{host}:{port}", vmc_rate=60.0, api="tcp://127.0.0.1:*",
                      bvh=str(tmp_path / "t.bvh"))
    w.open(WorkerContext("publish"))
    api = next(p for p in w.publishers if type(p).__name__ == "ZmqApiPublisher")
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.connect(api.endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    try:
        got = None
        for i in range(100):
            w.process("skeleton", skeleton_frame(i, time.monotonic_ns()))
            if sub.poll(20):
                got = decode_api(sub.recv_multipart())
                break
        assert got is not None
        vmc = decode([rx.recv(MAX_DATAGRAM_BYTES + 100) for _ in range(4)])
        assert any(a == "/VMC/Ext/Bone/Pos" for a, _, _ in vmc)
    finally:
        sub.close(0)
        w.close()
        rx.close()
    assert (tmp_path / "t.bvh").is_file()
    c = w.counters()
    assert c["published"] >= 1 and c["vmc_poses"] >= 1 and c["publish_errors"] == 0


def _args(*flags: str):  # noqa: ANN202 - argparse namespace
    return build_parser().parse_args(["demo", *flags])


def test_flags_reach_the_publish_stage() -> None:
    args = _args("--vmc", "192.168.1.20:40000", "--vmc-rate", "90", "--api")
    cfg = graph_config(args, [StageConfig("publish", "publish", {"bvh": "x.bvh"})])
    assert cfg.stage("publish").params == {
        "bvh": "x.bvh", "vmc": "192.168.1.20:40000", "vmc_rate": 90.0,
        "vmc_mode": "interpolate", "api": "tcp://127.0.0.1:5599", "allow_remote": False}
    assert _args("--vmc").vmc == "127.0.0.1:39539"


def test_bad_flags_get_clear_errors(capsys) -> None:
    with pytest.raises(SystemExit):
        _args("--vmc", "127.0.0.1:port")
    assert "port 'port' is not a number" in capsys.readouterr().err
    stage = [StageConfig("publish", "publish", {})]
    with pytest.raises(TransportError, match="refusing to bind"):
        graph_config(_args("--api", "tcp://0.0.0.0:5599"), stage)
    with pytest.raises(ConfigError, match="--vmc-rate 0"):
        graph_config(_args("--vmc", "--vmc-rate", "0"), stage)
