"""``--web [HOST:]PORT`` and ``--https``: the web server, on its own thread, beside the graph.

``dancingbox live/demo --web 8080`` starts :class:`WebServer` before the graph (so a busy
port fails at once, before any stage runs), prints the page's URL with the session's random
token, and connects it to the graph's streams and control endpoint once the supervisor has
planned them (:meth:`WebServer.attach`, the ``on_start`` hook of :func:`rt.live.run_graph`).
The server runs an asyncio loop in a daemon thread; the graph's control endpoint is reached
through :class:`rt.control.ControlClient` on one worker thread (REQ sockets are not
thread-safe). Binding anything but loopback needs ``--allow-remote``. With
``--source webrtc`` the graph's capture stage is the camera relay's reader
(:func:`WebServer.adapt_stages`).
"""

from __future__ import annotations

import argparse
import asyncio
import secrets
import shutil
import sys
import tempfile
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from rt.config import StageConfig
from rt.messages import ControlMessage

START_TIMEOUT_S = 10.0


class WebError(ValueError):
    """The web server cannot start as asked; the text says why."""


def add_web_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--web", metavar="[HOST:]PORT", default=None,
                   help="serve the web preview (video, 3D view, click prompting, camera "
                   "mode) on PORT, e.g. --web 8080 -> http://127.0.0.1:8080 (default off; "
                   "hosts other than loopback need --allow-remote)")
    p.add_argument("--https", nargs="?", const="", default=None, metavar="DIR",
                   help="with --web: serve https with a self-signed certificate kept in DIR "
                   "(default ~/.cache/dancingbox/tls); phones open the camera only on https")


def parse_web_address(text: str) -> tuple[str, int]:
    """'8080' | 'HOST:8080' | '[::1]:8080' -> (host, port); loopback when no host is given."""
    host, sep, port = str(text).rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    try:
        n = int(port)
    except ValueError:
        raise WebError(f"--web {text!r}: expected [HOST:]PORT, e.g. 8080") from None
    if not 0 <= n <= 65535:
        raise WebError(f"--web {text!r}: port {n} is not in 0..65535")
    return host or "127.0.0.1", n


class ControlSender:
    """Async front of a ControlClient living on one worker thread."""

    def __init__(self) -> None:
        self.endpoint: str | None = None
        self.curve: Any = None
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="web-control")
        self.client: Any = None

    def _send(self, msgs: list[ControlMessage]) -> list[str]:
        if self.endpoint is None:
            return ["error: the graph has not started yet; try again in a moment"] * len(msgs)
        if self.client is None:
            from rt.control import ControlClient

            self.client = ControlClient(self.endpoint, curve=self.curve)
        return [self.client.send(m) for m in msgs]

    async def __call__(self, msgs: Sequence[ControlMessage]) -> list[str]:
        return await asyncio.get_running_loop().run_in_executor(self.pool, self._send,
                                                                list(msgs))

    def close(self) -> None:
        def _close() -> None:
            if self.client is not None:
                self.client.close()

        self.pool.submit(_close).result(timeout=5)
        self.pool.shutdown(wait=False)


class WebServer:
    """The server of one run. names: part names; camera: the session's camera map (or None);
    source: the source kind; record_root: the recordings folder (BVH of recorded takes)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, *,
                 names: Sequence[str] = (), camera: dict[str, Any] | None = None,
                 source: str = "synthetic", record_root: str | Path | None = None,
                 allow_remote: bool = False, https: str | None = None) -> None:
        from rt.transport import is_loopback, tcp_endpoint

        if not is_loopback(tcp_endpoint(host, port)) and not allow_remote:
            raise WebError(f"refusing to serve the web page on {host}: it is reachable from "
                           "other machines. Use 127.0.0.1 (the default) or pass --allow-remote")
        self.host, self.port, self.https = host, port, https
        self.names, self.camera, self.source = list(names), camera, source
        self.record_root = Path(record_root) if record_root else None
        self.token = secrets.token_urlsafe(18)
        self.control = ControlSender()
        self.tmp: Path | None = None  # camera mode: a private (0700) folder for its socket
        self.camera_endpoint: str | None = None
        if source == "webrtc":
            self.tmp = Path(tempfile.mkdtemp(prefix="dbx-web-"))
            self.camera_endpoint = f"ipc://{self.tmp}/camera.sock"
        self.loop: asyncio.AbstractEventLoop | None = None
        self.thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: str | None = None
        self._stopping: asyncio.Event | None = None
        self.hub: Any = None
        self.relay: Any = None

    @property
    def url(self) -> str:
        scheme = "https" if self.https is not None else "http"
        host = f"[{self.host}]" if ":" in self.host else self.host
        shown = "127.0.0.1" if host in ("0.0.0.0", "[::]") else host
        return f"{scheme}://{shown}:{self.port}/?token={self.token}"

    def adapt_stages(self, stages: list[StageConfig]) -> list[StageConfig]:
        """Camera mode: the capture stage reads the camera relay instead of a device."""
        if self.camera_endpoint is None:
            return stages
        return [StageConfig("capture", "rt.web.relay_stage:RelayCaptureWorker",
                            {"endpoint": self.camera_endpoint}) if s.name == "capture" else s
                for s in stages]

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Bind and serve (in a thread); WebError when that fails."""
        self.thread = threading.Thread(target=self._run, name="web", daemon=True)
        self.thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            self._error = self._error or f"did not start within {START_TIMEOUT_S:g} s"
        if self._error:
            self.stop()
            raise WebError(f"web server on {self.host}:{self.port}: {self._error}")

    def attach(self, sup: Any) -> None:
        """Connect to a started supervisor's streams and control endpoint; print the URL."""
        self.connect(sup.endpoints, sup.endpoints["_control_in"], sup.curve)
        print(f"web preview: {self.url}", file=sys.stderr, flush=True)

    def connect(self, endpoints: dict[str, str], control: str, curve: Any = None) -> None:
        self.control.endpoint, self.control.curve = control, curve
        assert self.loop is not None
        asyncio.run_coroutine_threadsafe(self._subscribe(endpoints, curve),
                                         self.loop).result(START_TIMEOUT_S)

    def stop(self) -> None:
        if self.loop is not None and self._stopping is not None and self.loop.is_running():
            self.loop.call_soon_threadsafe(self._stopping.set)
        if self.thread is not None:
            self.thread.join(START_TIMEOUT_S)
        self.control.close()
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)

    # ------------------------------------------------------------------ the loop thread

    def _run(self) -> None:
        self.loop = asyncio.new_event_loop()
        try:
            self.loop.run_until_complete(self._serve())
        except Exception as e:  # noqa: BLE001 - reported to start()
            self._error = f"{type(e).__name__}: {e}"
        finally:
            self._ready.set()
            self.loop.close()

    async def _serve(self) -> None:
        import zmq.asyncio
        from aiohttp import web

        from rt.sources import camera_from_dict
        from rt.web.server import WebContext, make_app
        from rt.web.streams import StreamHub

        self._stopping = asyncio.Event()
        intr, wfc = camera_from_dict(self.camera)
        self.hub = StreamHub(self.names, (intr, wfc) if intr is not None and wfc is not None
                             else None)
        self.zctx = zmq.asyncio.Context()
        ssl_ctx = None
        if self.https is not None:
            from rt.web.tls import ensure_certificate, server_context

            ssl_ctx = server_context(*ensure_certificate(self.https or None, [self.host]))
        offer = None
        if self.camera_endpoint is not None:
            from rt.web.camera import CameraRelay

            self.relay = CameraRelay(self.camera_endpoint)
            offer = self.relay.offer
        ctx = WebContext(self.token, self.hub, self.control, source=self.source,
                         record_root=self.record_root, offer=offer)
        runner = web.AppRunner(make_app(ctx), access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self.port, ssl_context=ssl_ctx)
        try:
            await site.start()
        except OSError as e:
            self._error = f"cannot listen: {e.strerror or e}"
            await runner.cleanup()
            return
        self.port = site._server.sockets[0].getsockname()[1]  # the real one for port 0
        tasks = [asyncio.create_task(self.hub.frame_loop()),
                 asyncio.create_task(self.hub.stats_loop())]
        self._tasks = tasks
        self._ready.set()
        try:
            await self._stopping.wait()
        finally:
            for t in self._tasks:
                t.cancel()
            if self.relay is not None:
                await self.relay.close()
            await runner.cleanup()
            self.zctx.destroy(linger=0)

    async def _subscribe(self, endpoints: dict[str, str], curve: Any) -> None:
        import zmq

        from rt.transport import open_socket
        from rt.web.streams import STREAMS

        for stream in STREAMS:
            if stream in endpoints:
                sock = open_socket(self.zctx, zmq.SUB, endpoints[stream], bind=False,
                                   curve=curve, hwm=8)
                self._tasks.append(asyncio.create_task(self.hub.read(sock, stream)))


def web_from_args(args: argparse.Namespace, *, names: Sequence[str],
                  camera: dict[str, Any] | None, source: str,
                  record_root: str | Path | None) -> WebServer | None:
    """The started server for ``--web`` (None without it); WebError when it cannot start."""
    if not getattr(args, "web", None):
        if getattr(args, "https", None) is not None:
            raise WebError("--https needs --web [HOST:]PORT")
        return None
    host, port = parse_web_address(args.web)
    server = WebServer(host, port, names=names, camera=camera, source=source,
                       record_root=record_root, allow_remote=bool(args.allow_remote),
                       https=args.https)
    server.start()
    return server
