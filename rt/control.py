"""The control channel: UI commands in, one ordered control stream out to every stage.

Endpoint for UIs (the web page, scripts, ``dancingbox live`` stdin): a ZeroMQ ROUTER socket,
by default ``ipc://<run dir>/control-in.sock`` (``--control tcp://127.0.0.1:PORT`` to choose
one). Connect a REQ socket, send one encoded control message (:func:`rt.messages.encode`:
``Click``, ``TextPrompt``, ``Reset``, ``Keyframe``, ``RecordStart``, ``RecordStop``) and read
the one-part reply: ``b"ok <control_id>"`` or ``b"error: <reason>"``. :class:`ControlClient`
does this. Data messages and undecodable bytes are refused with the reason (and counted).

The hub numbers accepted messages itself (``control_id`` = 1, 2, ... per run: ids chosen by
different clients cannot collide) and republishes them on an XPUB socket that every stage
subscribes to. Whenever a subscriber (re)connects -- e.g. a restarted stage -- the hub replays
the state-defining history: the clicks and the text prompt since the last ``Reset``, and the
active ``RecordStart``; stages ignore ids they have already applied.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import zmq

from rt.messages import (
    GROUND_PART,
    Click,
    ControlMessage,
    Keyframe,
    Message,
    MessageError,
    RecordStart,
    RecordStop,
    Reset,
    TextPrompt,
    decode,
    encode,
)
from rt.transport import CurveKeys, open_socket

log = logging.getLogger(__name__)

#: Clicks remembered for replay (a UI that clicks forever must not grow the log forever).
MAX_REPLAY_CLICKS = 64


class ControlHub:
    """ROUTER in (UIs), XPUB out (stages), with the replay log (module docstring)."""

    def __init__(self, ctx: zmq.Context, endpoint: str, stages_endpoint: str, *,
                 allow_remote: bool = False, curve: CurveKeys | None = None) -> None:
        self.endpoint = endpoint
        self.router = open_socket(ctx, zmq.ROUTER, endpoint, bind=True, curve=curve,
                                  allow_remote=allow_remote, hwm=1000)
        self.xpub = open_socket(ctx, zmq.XPUB, stages_endpoint, bind=True, curve=curve,
                                allow_remote=allow_remote, hwm=1000)
        self.xpub.setsockopt(zmq.XPUB_VERBOSE, 1)  # hear every (re)subscription
        self.next_id = 1
        self.clicks: list[ControlMessage] = []
        self.text: ControlMessage | None = None
        self.recording: ControlMessage | None = None
        self.accepted: list[ControlMessage] = []  # everything accepted, for the caller
        self.rejected = 0
        self.replays = 0

    @property
    def sockets(self) -> tuple[zmq.Socket, zmq.Socket]:
        return self.router, self.xpub

    def submit(self, msg: ControlMessage) -> ControlMessage:
        """Number, remember and publish one control message (also for in-process callers)."""
        import dataclasses

        msg = dataclasses.replace(msg, control_id=self.next_id)
        self.next_id += 1
        if isinstance(msg, Reset):
            self.clicks.clear()
            self.text = None
        elif isinstance(msg, Click):
            self.clicks = [*self.clicks, msg][-MAX_REPLAY_CLICKS:]
        elif isinstance(msg, TextPrompt):
            self.text = msg
        elif isinstance(msg, RecordStart):
            self.recording = msg
        elif isinstance(msg, RecordStop):
            self.recording = None
        self.accepted.append(msg)
        self.xpub.send_multipart(encode(msg))
        return msg

    def history(self) -> list[ControlMessage]:
        """What a (re)joining stage needs, in id order."""
        items = [*self.clicks, *([self.text] if self.text else []),
                 *([self.recording] if self.recording else [])]
        return sorted(items, key=lambda m: m.control_id)

    def poll_in(self) -> None:
        """Handle everything readable on both sockets (non-blocking)."""
        while True:
            try:
                frames = self.router.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            self._request(frames)
        while True:
            try:
                event = self.xpub.recv(zmq.NOBLOCK)
            except zmq.Again:
                break
            if event[:1] == b"\x01":  # a subscriber joined: replay the state
                self.replays += 1
                for msg in self.history():
                    self.xpub.send_multipart(encode(msg))

    def _request(self, frames: list[bytes]) -> None:
        # REQ clients send [identity, (request id,) b"", parts...]; DEALER clients may omit
        # the delimiter. A message's header part is never empty, so the envelope ends at the
        # first empty frame.
        cut = next((i for i, f in enumerate(frames[:4]) if f == b""), 0)
        envelope, rest = frames[: cut + 1], frames[cut + 1:]
        try:
            msg: Message = decode(rest)
            if not isinstance(msg, ControlMessage):
                raise MessageError("t", f"{msg.TAG!r} is a data message; the control endpoint "
                                   "takes control messages only")
            reply = f"ok {self.submit(msg).control_id}".encode()
        except MessageError as e:
            self.rejected += 1
            log.warning("control: rejected a message (%s)", e)
            reply = f"error: {e}".encode()
        self.router.send_multipart([*envelope, reply])


class ControlClient:
    """Send control messages to a running graph's control endpoint (REQ socket)."""

    def __init__(self, endpoint: str, *, timeout_s: float = 2.0,
                 curve: CurveKeys | None = None, ctx: zmq.Context | None = None) -> None:
        self.ctx = ctx or zmq.Context.instance()
        self.sock = open_socket(self.ctx, zmq.REQ, endpoint, bind=False, curve=curve)
        self.sock.rcvtimeo = int(timeout_s * 1000)
        self.sock.setsockopt(zmq.REQ_RELAXED, 1)  # a timed-out request does not wedge us
        self.sock.setsockopt(zmq.REQ_CORRELATE, 1)

    def send(self, msg: ControlMessage | Sequence[bytes]) -> str:
        """Send one message (or raw parts); returns the reply text ('ok 3' / 'error: ...')."""
        parts = encode(msg) if isinstance(msg, ControlMessage) else list(msg)
        self.sock.send_multipart(parts)
        try:
            return self.sock.recv().decode("utf-8", "replace")
        except zmq.Again:
            return "error: no reply from the control endpoint (is the graph running?)"

    def close(self) -> None:
        self.sock.close(0)


# ------------------------------------------------------------------ text commands

COMMAND_HELP = """control commands (one per line):
  clicks NAME:X,Y[;X,Y] ...   click parts on frame 0 (the --clicks syntax; 'ground:x,y')
  click PART X Y [FRAME] [neg] one click on part index PART (or 'ground') of frame FRAME
  text WORDS...               text prompt for the motion model ('text' alone clears it)
  reset                       reset tracking and generation
  key [LABEL]                 mark this moment
  record NAME | record stop   start / stop recording into NAME
  quit                        stop the run"""


class CommandError(ValueError):
    """A control command line that cannot be understood; the message says why."""


def clicks_to_messages(text: str, frame_id: int = 0) -> list[Click]:
    """The ``--clicks`` syntax -> Click messages (part k = k-th named part, in order)."""
    from capture.prompts import PromptError, parse_clicks

    try:
        prompts = parse_clicks(text)
    except PromptError as e:
        raise CommandError(str(e)) from None
    out = [Click(control_id=0, x=float(x), y=float(y), part=k, frame_id=frame_id)
           for k, p in enumerate(prompts.parts) for x, y in p.points]
    if prompts.ground is not None:
        out.append(Click(control_id=0, x=float(prompts.ground[0]), y=float(prompts.ground[1]),
                         part=GROUND_PART, frame_id=frame_id))
    return out


def parse_command(line: str) -> list[ControlMessage] | None:
    """One command line (:data:`COMMAND_HELP`) -> control messages; None for ``quit``."""
    words = line.split()
    if not words:
        return []
    cmd, args = words[0].lower(), words[1:]
    try:
        if cmd == "quit":
            return None
        if cmd == "clicks":
            return list(clicks_to_messages(" ".join(args)))
        if cmd == "click":
            if len(args) < 3:
                raise CommandError("usage: click PART X Y [FRAME] [neg]")
            part = GROUND_PART if args[0].lower() == "ground" else int(args[0])
            frame = int(args[3]) if len(args) > 3 and args[3] != "neg" else 0
            return [Click(control_id=0, x=float(args[1]), y=float(args[2]), part=part,
                          frame_id=frame, positive="neg" not in args[3:])]
        if cmd == "text":
            return [TextPrompt(control_id=0, text=" ".join(args))]
        if cmd == "reset":
            return [Reset(control_id=0)]
        if cmd in ("key", "keyframe"):
            return [Keyframe(control_id=0, label=" ".join(args))]
        if cmd in ("record", "rec"):
            if not args:
                raise CommandError("usage: record NAME | record stop")
            if args[0] == "stop":
                return [RecordStop(control_id=0)]
            name = args[1] if args[0] == "start" and len(args) > 1 else args[0]
            return [RecordStart(control_id=0, name=name)]
    except MessageError as e:
        raise CommandError(f"{cmd}: {e}") from None
    except ValueError as e:
        raise CommandError(f"{cmd}: {e}") from None
    raise CommandError(f"unknown command {cmd!r}\n{COMMAND_HELP}")
