"""Fixtures for the web tests: a real control hub on a thread, tiny messages, a test server."""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import numpy as np
import pytest
import zmq
from aiohttp.test_utils import TestClient, TestServer

from rt.control import ControlHub
from rt.messages import NUM_JOINTS, BoxFrame, SkeletonFrame, VideoFrame
from rt.web.launch import ControlSender
from rt.web.server import WebContext, make_app
from rt.web.streams import StreamHub


def video(frame_id: int, w: int = 640, h: int = 480) -> VideoFrame:
    """A gradient frame (so JPEGs are not uniform)."""
    x = np.linspace(0, 255, w, dtype=np.float32)[None, :, None]
    y = np.linspace(0, 255, h, dtype=np.float32)[:, None, None]
    px = np.concatenate([np.broadcast_to(x, (h, w, 1)), np.broadcast_to(y, (h, w, 1)),
                         np.full((h, w, 1), 90.0)], axis=2).astype(np.uint8)
    return VideoFrame(frame_id=frame_id, capture_ns=time.monotonic_ns(), width=w, height=h,
                      pixel_format="bgr8", pixels=px)


def skeleton(frame_id: int, x: float = 0.0) -> SkeletonFrame:
    """The canonical rest pose at x (identity local rotations)."""
    from models.skeleton import CANONICAL, REST_PELVIS_HEIGHT

    root = np.array([x, REST_PELVIS_HEIGHT, 0.0])
    rot = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3))
    pos = CANONICAL.fk(rot, root)[0]
    q = np.zeros((NUM_JOINTS, 4), np.float32)
    q[:, 0] = 1
    return SkeletonFrame(frame_id=frame_id, capture_ns=time.monotonic_ns() - 5_000_000,
                         stamps=(("generator", time.monotonic_ns()),),
                         positions=pos.astype(np.float32), rotations=q,
                         root_translation=root.astype(np.float32),
                         foot_contacts=np.ones(4, bool))


def boxes(frame_id: int, valid: bool = True) -> BoxFrame:
    from models.geometry import box_to_corners

    corners = box_to_corners(np.array([[0.0, 0.1, 0.0]]), np.eye(3)[None],
                             np.full((1, 3), 0.05))
    return BoxFrame(frame_id=frame_id, capture_ns=time.monotonic_ns(),
                    corners=corners.astype(np.float32), part_ids=np.array([0], np.uint8),
                    valid=np.array([valid]), confidence=np.array([1.0], np.float32))


class HubThread:
    """A real ControlHub (UI ROUTER + stage XPUB) polled on a thread."""

    def __init__(self, folder: Path) -> None:
        self.ctx = zmq.Context()
        self.endpoint = f"ipc://{folder}/control-in.sock"
        self.hub = ControlHub(self.ctx, self.endpoint, f"ipc://{folder}/control.sock")
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        poller = zmq.Poller()
        for s in self.hub.sockets:
            poller.register(s, zmq.POLLIN)
        while not self.stop.is_set():
            if poller.poll(20):
                self.hub.poll_in()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.ctx.destroy(linger=0)


@pytest.fixture
def short_dir() -> Iterator[Path]:
    """A short private folder (unix socket paths are limited to 108 bytes)."""
    import shutil

    d = Path(tempfile.mkdtemp(prefix="dbxw-"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def control_hub(short_dir: Path) -> Iterator[HubThread]:
    h = HubThread(short_dir)
    yield h
    h.close()


@pytest.fixture
async def web(control_hub: HubThread, tmp_path: Path) -> AsyncIterator[tuple[TestClient,
                                                                           WebContext]]:
    """A test client of the app with a real control hub; one 640x480 frame already seen."""
    sender = ControlSender()
    sender.endpoint = control_hub.endpoint
    hub = StreamHub(["head", "body"])
    hub.on_message("video", video(7))
    ctx = WebContext("s3cret-token", hub, sender, record_root=tmp_path / "recordings")
    client = TestClient(TestServer(make_app(ctx)))
    await client.start_server()
    try:
        yield client, ctx
    finally:
        await client.close()
        sender.close()


TOKEN = {"X-Dancingbox-Token": "s3cret-token"}
