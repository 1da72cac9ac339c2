"""The live graph's configuration: one TOML file (tomllib) or the same fields from CLI flags.

Example (every key optional except the stages' ``kind``)::

    [graph]
    transport = "ipc"          # "ipc" (one machine) or "tcp"
    host = "127.0.0.1"         # tcp: address stages bind; non-loopback needs allow_remote
    allow_remote = false       # allow binding non-loopback addresses
    curve_keys = ""            # folder with curve_keys.toml (created if missing): CURVE on
    control = ""               # UI control endpoint (default ipc://<run dir>/control-in.sock)
    run_dir = ""               # ipc socket folder (default: a fresh private temp folder)
    seconds = 0                # stop after this long (0 = until Ctrl-C / the source ends)
    hang_timeout_s = 5.0       # a stage silent this long is killed and restarted

    [graph.ports]              # tcp: fixed port per stream (others: a free port)
    skeleton = 5601

    [stages.capture]
    kind = "capture"           # a built-in stage (rt.worker.STAGE_KINDS) or "module:Class"
    params = { source = "synthetic" }

    [stages.generator]
    kind = "generator"
    remote = true              # started by hand on another machine (python -m rt.runner
                               # --spec FILE); the supervisor writes the spec file for it

Streams are wired by name: each stage binds its worker's declared outputs, and connects its
declared inputs to whichever stage produces them.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rt.worker import Worker, load_worker


class ConfigError(ValueError):
    """A bad graph configuration; the message names the key and the problem."""


@dataclass
class StageConfig:
    name: str
    kind: str
    params: dict[str, Any] = field(default_factory=dict)
    remote: bool = False  # not spawned here; run by hand elsewhere with the written spec
    restart: bool = True  # restart it when it dies

    def worker_class(self) -> type[Worker]:
        try:
            return load_worker(self.kind)
        except (ValueError, ImportError) as e:
            raise ConfigError(f"stages.{self.name}.kind: {e}") from None


@dataclass
class GraphConfig:
    stages: list[StageConfig] = field(default_factory=list)
    transport: str = "ipc"
    host: str = "127.0.0.1"
    allow_remote: bool = False
    curve_keys: str = ""
    control: str = ""
    run_dir: str = ""
    seconds: float = 0.0
    hang_timeout_s: float = 5.0
    startup_timeout_s: float = 30.0
    ports: dict[str, int] = field(default_factory=dict)
    observe: list[str] = field(default_factory=lambda: ["boxes_cam", "boxes", "skeleton"])

    def __post_init__(self) -> None:
        if self.transport not in ("ipc", "tcp"):
            raise ConfigError(f"graph.transport: expected 'ipc' or 'tcp', got {self.transport!r}")
        names = [s.name for s in self.stages]
        if len(set(names)) != len(names):
            raise ConfigError(f"stages: duplicate stage names in {names}")
        if self.seconds < 0:
            raise ConfigError(f"graph.seconds must be >= 0, got {self.seconds}")

    def stage(self, name: str) -> StageConfig | None:
        return next((s for s in self.stages if s.name == name), None)

    def wiring(self) -> tuple[dict[str, str], dict[str, list[str]]]:
        """(stream -> producing stage, stage -> input streams it connects)."""
        producer: dict[str, str] = {}
        classes = {s.name: s.worker_class() for s in self.stages}
        for s in self.stages:
            for stream in classes[s.name].OUTPUTS:
                if stream in producer:
                    raise ConfigError(f"stream {stream!r} is produced by both "
                                      f"{producer[stream]!r} and {s.name!r}")
                producer[stream] = s.name
        inputs = {s.name: [i for i in classes[s.name].INPUTS if i in producer]
                  for s in self.stages}
        return producer, inputs


_GRAPH_KEYS = {"transport", "host", "allow_remote", "curve_keys", "control", "run_dir",
               "seconds", "hang_timeout_s", "startup_timeout_s", "ports", "observe"}
_STAGE_KEYS = {"kind", "params", "remote", "restart"}


def parse_config(data: dict[str, Any]) -> GraphConfig:
    """A parsed TOML document -> GraphConfig (unknown keys are errors, not silently ignored)."""
    unknown = set(data) - {"graph", "stages"}
    if unknown:
        raise ConfigError(f"unknown top-level key(s) {sorted(unknown)}; expected [graph], "
                          "[stages.NAME]")
    graph = dict(data.get("graph", {}))
    bad = set(graph) - _GRAPH_KEYS
    if bad:
        raise ConfigError(f"graph: unknown key(s) {sorted(bad)}; known: {sorted(_GRAPH_KEYS)}")
    stages = []
    for name, body in data.get("stages", {}).items():
        if not isinstance(body, dict) or "kind" not in body:
            raise ConfigError(f"stages.{name}: a table with at least 'kind'")
        bad = set(body) - _STAGE_KEYS
        if bad:
            raise ConfigError(f"stages.{name}: unknown key(s) {sorted(bad)}")
        if not isinstance(body.get("params", {}), dict):
            raise ConfigError(f"stages.{name}.params: expected a table")
        stages.append(StageConfig(name, str(body["kind"]), dict(body.get("params", {})),
                                  bool(body.get("remote", False)),
                                  bool(body.get("restart", True))))
    try:
        return GraphConfig(stages=stages, **graph)
    except TypeError as e:
        raise ConfigError(f"graph: {e}") from None


def load_config(path: str | Path) -> GraphConfig:
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as e:
        raise ConfigError(f"config {path}: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config {path}: invalid TOML: {e}") from None
    return parse_config(data)
