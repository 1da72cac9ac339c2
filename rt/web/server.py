"""The aiohttp application: the page, its WebSocket, control, BVH download and camera offers.

Routes (``T`` = the session token printed at start; the page reads it from its own URL):

=========================  =====  ==========================================================
``GET /``                  open   the page (``static/index.html``)
``GET /static/...``        open   its scripts, styles and the vendored three.js
``GET /ws?token=T``        token  the stream WebSocket (schema :mod:`rt.web.protocol`); it
                                  also accepts control messages
``POST /api/control``      token  one control request (JSON), answered ``{"ok", ...}``
``GET /api/state``         token  the hello map and the current stats
``GET /api/bvh?take=X``    token  a BVH of the live take (``live``) or of recording ``X``
``POST /offer``            token  WebRTC offer ``{"sdp", "type"}`` -> answer (camera mode)
=========================  =====  ==========================================================

The token goes in the ``X-Dancingbox-Token`` header or a ``token`` query parameter and is
compared in constant time; a missing or wrong one gets 403. Every error is a JSON
``{"error": text}`` with a 4xx status (5xx only for a bug, which is logged); no request can
stop the server. Bodies and WebSocket messages over :data:`MAX_REQUEST_BYTES` are refused.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import tempfile
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from rt.messages import ControlMessage
from rt.web.protocol import (
    MAX_REQUEST_BYTES,
    TOKEN_HEADER,
    WEB_SCHEMA_VERSION,
    RequestError,
    parse_control,
    parse_json,
)
from rt.web.streams import Client, StreamHub

log = logging.getLogger(__name__)
STATIC_DIR = Path(__file__).resolve().parent / "static"
BVH_FPS = 20.0  # the skeleton stream's rate (the box stage resamples to 20 fps)

#: Sends control messages to the graph; returns one reply per message ("ok N" / "error: ...").
SendControl = Callable[[Sequence[ControlMessage]], Awaitable[list[str]]]


@dataclass
class WebContext:
    """What the routes need: the token, the stream hub, the control sender, the session."""

    token: str
    hub: StreamHub
    send_control: SendControl
    source: str = "synthetic"
    record_root: Path | None = None
    offer: Callable[[dict[str, Any]], Awaitable[dict[str, str]]] | None = None  # camera mode
    extra: dict[str, Any] = field(default_factory=dict)

    def takes(self) -> list[str]:
        from rt.recording import is_recording

        root = self.record_root
        if root is None or not root.is_dir():
            return []
        return sorted(p.name for p in root.iterdir() if is_recording(p))

    def hello(self) -> dict[str, Any]:
        from capture.draw import PALETTE
        from models.geometry import BOX_EDGES
        from models.skeleton import JOINT_NAMES, PARENTS

        names = self.hub.names + [f"part{k}" for k in range(len(self.hub.names), 8)]
        return {"type": "hello", "v": WEB_SCHEMA_VERSION, "parts": names,
                "colors": [f"#{r:02x}{g:02x}{b:02x}" for b, g, r in PALETTE],
                "joints": list(JOINT_NAMES), "parents": list(PARENTS),
                "box_edges": BOX_EDGES.tolist(), "source": self.source,
                "camera": self.offer is not None, "recording": self.hub.recording,
                "takes": self.takes(), **self.extra}


CTX = web.AppKey("ctx", WebContext)


def _error(status: int, text: str) -> web.Response:
    return web.json_response({"ok": False, "error": text}, status=status)


@web.middleware
async def errors(request: web.Request, handler: Any) -> web.StreamResponse:
    """Every failure becomes a JSON error; nothing escapes to stop the server."""
    try:
        return await handler(request)
    except RequestError as e:
        return _error(400, str(e))
    except web.HTTPRequestEntityTooLarge:
        return _error(413, f"request body over the {MAX_REQUEST_BYTES}-byte limit")
    except web.HTTPException as e:
        if e.status < 400:
            raise
        return _error(e.status, e.text or e.reason)
    except (asyncio.CancelledError, ConnectionResetError):
        raise
    except Exception as e:  # noqa: BLE001 - a bug must not take the server down
        log.exception("web: %s %s failed", request.method, request.path)
        return _error(500, f"internal error: {type(e).__name__}: {e}")


def _authorised(request: web.Request) -> bool:
    token = request.headers.get(TOKEN_HEADER) or request.query.get("token") or ""
    return hmac.compare_digest(token.encode(), request.app[CTX].token.encode())


def _need_token(request: web.Request) -> None:
    if not _authorised(request):
        raise web.HTTPForbidden(text="missing or wrong token: open the URL printed at start "
                                "(it ends in ?token=...)")


async def _control(ctx: WebContext, body: dict[str, Any]) -> dict[str, Any]:
    msgs = parse_control(body, ctx.hub.frame_size)
    replies = await ctx.send_control(msgs)
    bad = [r for r in replies if not r.startswith("ok")]
    if bad:
        return {"ok": False, "error": bad[0].removeprefix("error: ")}
    ctx.hub.on_control(msgs)
    return {"ok": True, "control_ids": [int(r.split()[1]) for r in replies]}


async def index(request: web.Request) -> web.StreamResponse:
    return web.FileResponse(STATIC_DIR / "index.html",
                            headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer"})


async def control(request: web.Request) -> web.Response:
    _need_token(request)
    body = parse_json(await request.read())
    reply = await _control(request.app[CTX], body)
    return web.json_response(reply, status=200 if reply["ok"] else 503)


async def state(request: web.Request) -> web.Response:
    _need_token(request)
    ctx: WebContext = request.app[CTX]
    return web.json_response({"hello": ctx.hello(), "stats": ctx.hub.stats()})


def _take_bvh(ctx: WebContext, take: str) -> bytes:
    from rt.outputs import write_skeleton_bvh

    if take == "live":
        frames = list(ctx.hub.take)
    else:
        from rt.offline import recording_events
        from rt.recording import RecordingError, is_recording, recording_dir

        if ctx.record_root is None:
            raise RequestError("this session keeps no recordings")
        try:
            path = recording_dir(ctx.record_root, take)
        except RecordingError as e:
            raise RequestError(str(e)) from None
        if not is_recording(path):
            raise web.HTTPNotFound(text=f"no recording named {take!r}")
        frames = [m for s, m in recording_events(path) if s == "skeleton"]
    if not frames:
        raise web.HTTPNotFound(text=f"take {take!r} has no skeleton frames yet")
    with tempfile.TemporaryDirectory() as d:
        path = write_skeleton_bvh(Path(d) / "take.bvh", frames, BVH_FPS)
        return path.read_bytes()


async def bvh(request: web.Request) -> web.Response:
    _need_token(request)
    take = request.query.get("take", "live")
    data = await asyncio.get_running_loop().run_in_executor(None, _take_bvh,
                                                            request.app[CTX], take)
    name = "live-take" if take == "live" else take
    return web.Response(body=data, content_type="text/plain", headers={
        "Content-Disposition": f'attachment; filename="{name}.bvh"'})


async def offer(request: web.Request) -> web.Response:
    _need_token(request)
    ctx: WebContext = request.app[CTX]
    if ctx.offer is None:
        raise web.HTTPNotFound(text="this session has no camera input: start it with "
                               "--source webrtc")
    return web.json_response(await ctx.offer(parse_json(await request.read())))


async def websocket(request: web.Request) -> web.StreamResponse:
    _need_token(request)
    ctx: WebContext = request.app[CTX]
    # +1: aiohttp refuses a message of exactly max_msg_size bytes; the limit is "over".
    ws = web.WebSocketResponse(max_msg_size=MAX_REQUEST_BYTES + 1, heartbeat=20.0)
    await ws.prepare(request)
    await ws.send_json(ctx.hello())
    client = Client(ws)
    ctx.hub.clients.add(client)
    pump = asyncio.create_task(client.pump())
    try:
        async for msg in ws:
            if msg.type == WSMsgType.TEXT:
                client.offer_text(await _ws_control(ctx, msg.data))
            elif msg.type == WSMsgType.BINARY:
                client.offer_text(_reply(None, {"ok": False, "error":
                                                "binary messages are not accepted"}))
    finally:
        ctx.hub.clients.discard(client)
        pump.cancel()
    return ws


def _reply(rid: object, body: dict[str, Any]) -> str:
    import json

    return json.dumps({"type": "reply", "id": rid, **body})


async def _ws_control(ctx: WebContext, text: str) -> str:
    rid = None
    try:
        body = parse_json(text)
        rid = body.pop("id", None)
        return _reply(rid, await _control(ctx, body))
    except RequestError as e:
        return _reply(rid, {"ok": False, "error": str(e)})
    except (asyncio.CancelledError, ConnectionResetError):
        raise
    except Exception as e:  # noqa: BLE001 - a bug must not end the page's WebSocket (the
        # middleware cannot answer once the socket is upgraded: its 500 would corrupt it)
        log.exception("web: WebSocket control message failed")
        return _reply(rid, {"ok": False, "error": f"internal error: {type(e).__name__}: {e}"})


def make_app(ctx: WebContext) -> web.Application:
    app = web.Application(client_max_size=MAX_REQUEST_BYTES, middlewares=[errors])
    app[CTX] = ctx
    app.router.add_get("/", index)
    app.router.add_static("/static/", STATIC_DIR, follow_symlinks=False)
    app.router.add_get("/ws", websocket)
    app.router.add_post("/api/control", control)
    app.router.add_get("/api/state", state)
    app.router.add_get("/api/bvh", bvh)
    app.router.add_post("/offer", offer)
    return app
