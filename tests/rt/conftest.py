"""Fixtures for the runtime tests: short ipc dirs, supervisors that are always shut down
(the /proc helpers children_of and alive are in bench.monitor)."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest


@pytest.fixture
def run_dir() -> Iterator[Path]:
    """A short private folder for ipc sockets (unix socket paths are limited to 108 bytes)."""
    d = Path(tempfile.mkdtemp(prefix="dbxt-"))
    yield d
    for p in d.rglob("*"):
        if p.is_file() or p.is_socket():
            p.unlink(missing_ok=True)
    for p in sorted(d.rglob("*"), reverse=True):
        p.rmdir() if p.is_dir() else None
    d.rmdir()


@pytest.fixture
def supervisors() -> Iterator[list]:
    """Append Supervisors here; teardown shuts every one down (kills their stages)."""
    made: list = []
    yield made
    for sup in made:
        sup.stop_event.set()
        sup.shutdown()
