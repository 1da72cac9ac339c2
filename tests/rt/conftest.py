"""Fixtures for the runtime tests: short ipc dirs, supervisors that are always shut down,
and a /proc helper to find child processes (no psutil)."""

from __future__ import annotations

import os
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


def children_of(pid: int) -> list[int]:
    """Direct children of ``pid`` (from /proc/*/stat)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid:
            out.append(int(entry))
    return out


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"
