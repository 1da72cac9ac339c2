"""Bounded latency: a busy stage takes the newest input, so its backlog never grows.

A publisher sends a frame every 5 ms for 2 s into a stage that needs 50 ms per frame. With
the ``latest`` policy the age of each processed frame (processing start - capture_ns) stays
around one processing time and does not grow; the stale frames are counted as drops. The
same stage with policy ``all`` (a queue) is the counter-check: there the age climbs to many
processing times, so the test can tell the two apart.
"""

from __future__ import annotations

import threading
import time
from typing import ClassVar

import numpy as np
import zmq

from rt.runner import StageProcess, StageSpec
from rt.transport import Outlet, ipc_endpoint, open_socket
from rt.worker import Input, Worker
from tests.rt.doubles import box_frame

WORK_S = 0.05
SEND_EVERY_S = 0.005
RUN_S = 1.5


class BusyLatest(Worker):
    INPUTS: ClassVar[dict[str, Input]] = {"boxes": Input("latest")}
    ages: list[float]

    def process(self, stream, msg):  # noqa: ANN001, ANN201
        self.ages.append((time.monotonic_ns() - msg.capture_ns) / 1e9)
        time.sleep(WORK_S)
        return ()


class BusyQueue(BusyLatest):
    INPUTS: ClassVar[dict[str, Input]] = {"boxes": Input("all")}


def drive(run_dir, worker_cls) -> tuple[np.ndarray, dict[str, int], int]:
    ctx = zmq.Context()
    ep = ipc_endpoint(run_dir, "boxes")
    pub = Outlet("boxes", open_socket(ctx, zmq.PUB, ep, bind=True))
    worker = worker_cls()
    worker.ages = []
    stage = StageProcess(StageSpec(name="busy", kind="x", inputs={"boxes": ep}), worker=worker)
    t = threading.Thread(target=stage.run, daemon=True)
    t.start()
    time.sleep(0.3)  # connected
    sent = 0
    t_end = time.monotonic() + RUN_S
    while time.monotonic() < t_end:
        pub.send(box_frame(sent))
        sent += 1
        time.sleep(SEND_EVERY_S)
    time.sleep(0.2)
    counters = stage.counters()
    stage.stop.set()
    t.join(5)
    pub.sock.close(0)
    ctx.term()
    return np.array(worker.ages), counters, sent


def test_latest_keeps_the_age_bounded_and_counts_the_drops(run_dir) -> None:
    ages, counters, sent = drive(run_dir, BusyLatest)
    n = len(ages)
    print(f"\nlatest: sent {sent}, processed {n}, dropped {counters['dropped']}, "
          f"age ms p50 {np.median(ages) * 1e3:.1f} max {ages.max() * 1e3:.1f}, "
          f"first third {ages[: n // 3].mean() * 1e3:.1f} last third "
          f"{ages[-n // 3:].mean() * 1e3:.1f}")
    assert n >= 20  # ~40 at 50 ms each over 2 s
    assert np.median(ages) < WORK_S  # the newest frame: less than one processing time old
    assert ages.max() < 0.5  # bounded even when a loaded 2-core box stalls the process
    # no growth: a backlog would add a processing time (50 ms) per frame processed
    assert np.median(ages[-n // 3:]) < np.median(ages[: n // 3]) + WORK_S
    # everything not processed was counted as dropped (none lost silently)
    assert counters["dropped"] + counters["received"] >= sent - 5
    assert counters["dropped"] > sent // 2


def test_a_queue_instead_grows_a_backlog(run_dir) -> None:
    ages, counters, sent = drive(run_dir, BusyQueue)
    n = len(ages)
    print(f"\nall (queue): processed {n}, age ms max {ages.max() * 1e3:.1f}")
    assert ages.max() > 0.3
    assert ages[-n // 3:].mean() > ages[: n // 3].mean() + 0.1
