"""Fuzz targets ("schemas") for every decoder and network entry point (issue #10, hardening).

A schema is a hypothesis strategy of inputs and a ``check(input)`` that feeds one input to the
real decoder or entry point and classifies what happened:

``accepted``
    the input was taken and what came out holds the invariants: a decoded message re-encodes
    to the same content, no NaN reaches a VMC datagram, datagrams stay <= 1472 bytes, ...
``rejected``
    refused with the documented clean error (:class:`rt.messages.MessageError`,
    :class:`rt.web.protocol.RequestError`, :class:`rt.recording.RecordingError`, an OSC or
    report ``ValueError``, an HTTP 4xx, a drop counted by the stage with its reason);
``crash``
    anything else: another exception, a hang (over :data:`HANG_S`), an invariant broken
    (:class:`Crash`), a stage that stops or counts a worker error.

Inputs are valid encodings and their truncations, bit flips and splices, structurally valid
msgpack / JSON with fields of the wrong type, NaN / inf, sizes at and over every limit, and
deep nesting. :func:`fuzz` runs one schema with a case budget; ``tests/rt/test_fuzz.py`` runs
every schema with a small one, ``dancingbox bench fuzz`` (:mod:`bench.fuzz`) the long profile.
Importable without torch; hypothesis is needed (a test dependency).

The package, one concern per module: :mod:`.common` (outcomes, :class:`Schema`, generic
strategies and byte mangling), :mod:`.valid` (valid messages with absurd content),
:mod:`.messages` (the message decoders and the msgpack limits), :mod:`.zmq_links` (the ZeroMQ
entry points and socket decoders), :mod:`.web_json` (the control JSON), :mod:`.web` (the live
aiohttp app: HTTP, WebSocket, WebRTC offer), :mod:`.vmc` (the VMC / OSC senders),
:mod:`.recording` (recording segments) and :mod:`.runner` (:func:`run_case`, :func:`fuzz`).
This module re-exports what the fuzz command and tests use and holds the registry,
:data:`SCHEMAS` (its order is the order ``dancingbox bench fuzz`` runs them in).
"""

from __future__ import annotations

from collections.abc import Callable

# Re-exports (``name as name``) are what bench.fuzz and the tests use. No ``__all__`` on
# purpose: hypothesis draws string constants found in local modules, so a list of names here
# would change the derandomized inputs of every schema.
from bench.fuzz_schemas.common import ACCEPTED as ACCEPTED
from bench.fuzz_schemas.common import CRASH as CRASH
from bench.fuzz_schemas.common import HANG_S as HANG_S
from bench.fuzz_schemas.common import REJECTED as REJECTED
from bench.fuzz_schemas.common import TOKEN as TOKEN
from bench.fuzz_schemas.common import Crash as Crash
from bench.fuzz_schemas.common import Hang as Hang
from bench.fuzz_schemas.common import Schema as Schema
from bench.fuzz_schemas.common import add_field as add_field
from bench.fuzz_schemas.common import deep as deep
from bench.fuzz_schemas.messages import LimitsSchema, MessageSchema
from bench.fuzz_schemas.recording import RecordingSchema
from bench.fuzz_schemas.runner import Result as Result
from bench.fuzz_schemas.runner import fuzz as fuzz
from bench.fuzz_schemas.runner import run_case as run_case
from bench.fuzz_schemas.valid import VALID
from bench.fuzz_schemas.vmc import OscSchema, VmcSchema
from bench.fuzz_schemas.vmc import check_vmc as check_vmc
from bench.fuzz_schemas.web import SDP_OFFER as SDP_OFFER
from bench.fuzz_schemas.web import HttpControlSchema, OfferSchema, WebSocketSchema
from bench.fuzz_schemas.web import _Web as _Web
from bench.fuzz_schemas.web_json import ParseControlSchema
from bench.fuzz_schemas.zmq_links import (
    ApiSchema,
    ControlHubSchema,
    InletSchema,
    ReportSchema,
    StageSchema,
)

SCHEMAS: dict[str, Callable[[], Schema]] = {
    **{f"msg.{tag}": (lambda tag=tag: MessageSchema(tag)) for tag in VALID},
    **{cls.name: cls for cls in (
        LimitsSchema, InletSchema, StageSchema, ControlHubSchema, ReportSchema, ApiSchema,
        ParseControlSchema, HttpControlSchema, WebSocketSchema, OfferSchema, VmcSchema,
        OscSchema, RecordingSchema)},
}
SCHEMA_HELP: dict[str, str] = {name: make().what for name, make in SCHEMAS.items()}
