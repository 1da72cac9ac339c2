"""ZeroMQ plumbing between stages: endpoints, CURVE keys, and newest-wins inputs.

Every stream has one producer, which *binds* a PUB socket at the stream's endpoint; consumers
*connect* SUB sockets to it, so either side may restart and ZeroMQ reconnects by itself.

Endpoints: ``ipc://<run dir>/<stream>.sock`` on one machine (the run dir is private, 0700), or
``tcp://HOST:PORT`` when a stage runs elsewhere. Binding anything but loopback (127.0.0.1,
::1, localhost) needs ``allow_remote=True`` (the ``--allow-remote`` flag); remote links should
use CURVE (:class:`CurveKeys`): the binding side is the CURVE server, connecting sides are
clients, and a ZAP handler in each binding process admits only the configured client key.

Bounded latency: :class:`Inlet` drains its socket without blocking and, for ``latest``
inputs, keeps only the newest message; the older ones are counted in ``dropped`` (a small
high-water mark alone would still deliver stale frames). Inputs with policy ``all`` (control,
recording) deliver every message in order. A peer sending a part over
:data:`rt.messages.MAX_SINGLE_BYTES` is disconnected by libzmq itself (``maxmsgsize``)
before anything is allocated. Every message that fails to decode
(:class:`rt.messages.MessageError`: malformed or over the size limits) is dropped, counted in
``rejected`` and logged with its reason; the stage keeps running.
"""

from __future__ import annotations

import ipaddress
import logging
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import zmq

from rt.messages import MAX_SINGLE_BYTES, Message, MessageError, decode, encode

log = logging.getLogger(__name__)

#: Messages queued per socket and direction. Not small on purpose: when a queue is full, ZMQ
#: drops the *newest* messages at the sender (uncounted), so a drain would find only stale
#: ones. The receive queue must hold everything that arrives between two drains (a busy stage
#: at 30 fps: a few frames); `latest` inputs then discard the stale ones and count them. 64
#: bounds the memory (64 x 0.9 MB per 640x480 video input) of a stage stuck for ~2 s.
DEFAULT_HWM = 64
#: ... except a stream every consumer reads newest-wins (``latest``; the camera's video): its
#: publisher queues at most this many per consumer. A consumer starved of CPU (a saturated
#: machine) drains its input more slowly than 30 large frames a second arrive, and then the
#: 64 frames queued at the sender are all it ever finds: measured at 1280x720, 60 fps on 2
#: cores under load 11, glass-to-boxes p50 6.9 s / max 15 s at 64 against 1.4 / 1.9 s at 4.
#: At 4 a stale frame is at most 4 frames old when it is read; newer ones are dropped at the
#: sender meanwhile, which newest-wins would have dropped anyway.
LATEST_HWM = 4
#: Most messages one drain reads before handing over, so a flooding peer cannot starve the
#: other inputs of a stage (the rest are read on the next turn).
MAX_DRAIN = 256
#: Linger on close: pending messages are worthless once a stage stops.
LINGER_MS = 0
LOOPBACK_NAMES = {"localhost", "127.0.0.1", "::1", "[::1]"}


class TransportError(ValueError):
    """A bad endpoint or security setting; the message names the endpoint and the problem."""


# ------------------------------------------------------------------ endpoints


def ipc_endpoint(run_dir: str | Path, stream: str) -> str:
    """``ipc://`` endpoint of ``stream`` inside ``run_dir`` (the socket file is created there)."""
    path = Path(run_dir) / f"{stream}.sock"
    if len(str(path)) > 100:  # sun_path is 108 bytes on Linux
        raise TransportError(f"ipc path {path} is too long for a unix socket; use a shorter "
                             "--run-dir")
    return f"ipc://{path}"


def tcp_endpoint(host: str, port: int) -> str:
    return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"


def is_loopback(endpoint: str) -> bool:
    """True for ipc:// and inproc:// endpoints and tcp:// on a loopback address."""
    parts = urlsplit(endpoint)
    if parts.scheme in ("ipc", "inproc"):
        return True
    if parts.scheme != "tcp":
        raise TransportError(f"endpoint {endpoint!r}: expected ipc://, inproc:// or tcp://")
    host = (parts.hostname or "").strip("[]")
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # '*', an interface name or a DNS name: not loopback


def check_bind(endpoint: str, allow_remote: bool, curve: bool = True) -> None:
    """Refuse to bind a non-loopback endpoint unless remote access was asked for explicitly
    and, when ``curve`` is checked, unless the link is encrypted and authenticated: a remote
    ZeroMQ link without CURVE keys is refused."""
    if is_loopback(endpoint):
        return
    if not allow_remote:
        raise TransportError(
            f"refusing to bind {endpoint}: it is reachable from other machines. Bind "
            "127.0.0.1 (the default), or pass --allow-remote and --curve-keys DIR"
        )
    if not curve:
        raise TransportError(
            f"refusing to bind {endpoint} without CURVE: a link reachable from other machines "
            "must be encrypted and authenticated. Pass --curve-keys DIR (keys are created "
            "there if missing; copy curve_keys.toml to the other machine)"
        )


# ------------------------------------------------------------------ CURVE


@dataclass(frozen=True)
class CurveKeys:
    """CURVE key pairs (Z85 bytes): the server's (binding side) and one client's."""

    server_public: bytes
    server_secret: bytes
    client_public: bytes
    client_secret: bytes

    @staticmethod
    def generate() -> CurveKeys:
        sp, ss = zmq.curve_keypair()
        cp, cs = zmq.curve_keypair()
        return CurveKeys(sp, ss, cp, cs)

    def to_dict(self) -> dict[str, str]:
        return {k: getattr(self, k).decode("ascii") for k in self.__dataclass_fields__}

    @staticmethod
    def from_dict(d: dict[str, str]) -> CurveKeys:
        try:
            fields = CurveKeys.__dataclass_fields__
            keys = CurveKeys(**{k: str(d[k]).encode("ascii") for k in fields})
        except (KeyError, TypeError, UnicodeEncodeError) as e:
            raise TransportError(f"CURVE keys: missing or bad field ({e})") from None
        for name in CurveKeys.__dataclass_fields__:
            if len(getattr(keys, name)) != 40:
                raise TransportError(f"CURVE keys: {name} is not a 40-character Z85 key")
        return keys

    def save(self, folder: str | Path) -> None:
        """Write the keys as ``curve_keys.toml`` (mode 0600) for stages on other machines."""
        path = Path(folder) / "curve_keys.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.touch(mode=0o600)
        path.chmod(0o600)
        path.write_text("".join(f'{k} = "{v}"\n' for k, v in self.to_dict().items()))

    @staticmethod
    def load(folder: str | Path) -> CurveKeys:
        import tomllib

        path = Path(folder) / "curve_keys.toml"
        try:
            return CurveKeys.from_dict(tomllib.loads(path.read_text()))
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise TransportError(f"CURVE keys {path}: {e}") from None

    @staticmethod
    def load_or_create(folder: str | Path) -> CurveKeys:
        if (Path(folder) / "curve_keys.toml").exists():
            return CurveKeys.load(folder)
        keys = CurveKeys.generate()
        keys.save(folder)
        return keys


@dataclass
class _Zap:
    """Admits only the configured client public key (ZAP callback for pyzmq's authenticator)."""

    allowed: set[bytes]
    refused: int = 0

    def callback(self, domain: str, key: bytes) -> bool:
        ok = bytes(key) in self.allowed  # pyzmq passes the Z85-encoded public key
        if not ok:
            self.refused += 1
            log.warning("CURVE: refused a client with an unknown public key")
        return ok


def start_authenticator(ctx: zmq.Context, keys: CurveKeys):  # noqa: ANN201 - pyzmq type
    """A ZAP handler thread in this process admitting only ``keys.client_public``."""
    from zmq.auth.thread import ThreadAuthenticator

    auth = ThreadAuthenticator(ctx, log=logging.getLogger("rt.zap"))
    auth.start()
    auth.configure_curve_callback("*", credentials_provider=_Zap({keys.client_public}))
    return auth


def _secure(sock: zmq.Socket, server: bool, curve: CurveKeys | None) -> None:
    if curve is None:
        return
    if server:
        sock.curve_secretkey = curve.server_secret
        sock.curve_publickey = curve.server_public
        sock.curve_server = True
    else:
        sock.curve_secretkey = curve.client_secret
        sock.curve_publickey = curve.client_public
        sock.curve_serverkey = curve.server_public


def open_socket(ctx: zmq.Context, kind: int, endpoint: str, *, bind: bool,
                curve: CurveKeys | None = None, allow_remote: bool = False,
                hwm: int = DEFAULT_HWM) -> zmq.Socket:
    """A socket of ``kind`` bound or connected to ``endpoint`` (CURVE server when binding)."""
    sock = ctx.socket(kind)
    sock.linger = LINGER_MS
    sock.sndhwm = hwm
    sock.rcvhwm = hwm
    # libzmq drops a peer that sends a single part larger than this before allocating it;
    # smaller oversize messages are rejected by the decoder with a named reason.
    sock.maxmsgsize = MAX_SINGLE_BYTES
    if kind == zmq.SUB:
        sock.setsockopt(zmq.SUBSCRIBE, b"")
    _secure(sock, server=bind, curve=curve)
    try:
        if bind:
            check_bind(endpoint, allow_remote, curve=curve is not None)
            sock.bind(endpoint)
        else:
            sock.connect(endpoint)
    except zmq.ZMQError as e:
        sock.close(0)
        raise TransportError(f"cannot {'bind' if bind else 'connect'} {endpoint}: {e}") from None
    except TransportError:
        sock.close(0)
        raise
    return sock


# ------------------------------------------------------------------ data ports


@dataclass
class Outlet:
    """A PUB or XPUB socket publishing one stream. Sends never block (PUB drops at the HWM).

    On an XPUB socket (the stages' outlets, :mod:`rt.runner`) the outlet follows whether
    anyone subscribes (libzmq passes the first subscription and the last unsubscription up,
    also when a subscriber's process dies) and, while no one does, does not encode the
    message at all: the track stage's masks (zlib, about 1 ms a frame at 640x480) and tracks
    cost nothing on the way to the skeleton unless a recorder, the web preview or an observer
    reads them. Such messages are counted in ``unsubscribed``, not in ``sent``."""

    name: str
    sock: zmq.Socket
    sent: int = 0
    unsubscribed: int = 0
    subscribed: bool | None = None  # XPUB: anyone subscribed; None: PUB (always sends)

    def __post_init__(self) -> None:
        if self.sock.type == zmq.XPUB and self.subscribed is None:
            self.subscribed = False

    def wanted(self) -> bool:
        """Whether a message sent now reaches a subscriber (PUB: always assumed)."""
        if self.subscribed is None:
            return True
        while True:
            try:
                event = self.sock.recv(zmq.NOBLOCK)
            except zmq.Again:
                break
            if event[:1] == b"\x01":
                self.subscribed = True
            elif event[:1] == b"\x00":
                self.subscribed = False
        return self.subscribed

    def send(self, msg: Message) -> None:
        if not self.wanted():
            self.unsubscribed += 1
            return
        self.sock.send_multipart(encode(msg), copy=False)
        self.sent += 1


@dataclass
class Inlet:
    """A SUB socket reading one stream with policy ``latest`` (newest wins) or ``all``.

    Counters: ``received`` (decoded and handed over), ``dropped`` (stale messages discarded
    by a ``latest`` drain), ``rejected`` (failed to decode), ``last_error`` (the last reason).
    """

    name: str
    sock: zmq.Socket
    policy: str = "latest"
    received: int = 0
    dropped: int = 0
    rejected: int = 0
    last_error: str = ""

    def __post_init__(self) -> None:
        if self.policy not in ("latest", "all"):
            raise ValueError(f"input {self.name}: policy must be 'latest' or 'all'")

    def receive(self) -> list[Message]:
        """Everything readable now, without blocking: the newest message (``latest``) or all
        of them in order (``all``). Undecodable messages are counted and skipped."""
        raw: list[list[zmq.Frame]] = []
        for _ in range(MAX_DRAIN):
            try:
                raw.append(self.sock.recv_multipart(zmq.NOBLOCK, copy=False))
            except zmq.Again:
                break
        if not raw:
            return []
        out: list[Message] = []
        if self.policy == "latest":
            # Newest first; an undecodable newest falls back to the next newest.
            for i in range(len(raw) - 1, -1, -1):
                msg = self._decode(raw[i])
                if msg is not None:
                    self.dropped += i
                    out.append(msg)
                    break
        else:
            for parts in raw:
                msg = self._decode(parts)
                if msg is not None:
                    out.append(msg)
        self.received += len(out)
        return out

    def _decode(self, parts: list[zmq.Frame]) -> Message | None:
        try:
            return decode([p.buffer for p in parts])
        except MessageError as e:
            self.rejected += 1
            self.last_error = str(e)
            if self.rejected <= 5 or self.rejected % 100 == 0:  # a flood must not flood logs
                log.warning("input %s: rejected message #%d (%s)", self.name, self.rejected, e)
            return None
