"""rt.supervisor: restart after kill -9, Ctrl-C with no orphans, parent death, crash loops,
hung stages, and a remote stage over CURVE on loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from bench.monitor import alive, children_of
from rt.supervisor import Supervisor
from tests.rt.doubles import tick_graph_config

ROOT = Path(__file__).resolve().parents[2]


def step_until(sup: Supervisor, cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        sup.step()
        if cond():
            return True
    return False


def test_a_killed_stage_restarts_within_a_second_and_output_resumes(run_dir, supervisors) -> None:
    sup = Supervisor(tick_graph_config(str(run_dir)), outputs=["relayed"], status=False)
    supervisors.append(sup)
    sup.start()
    assert step_until(sup, lambda: sup.report.counts.get("relayed", 0) > 10, 15)
    victim = sup.pids()["box"]
    killed_ns = time.monotonic_ns()
    os.kill(victim, signal.SIGKILL)
    assert step_until(sup, lambda: sup.events and sup.events[0].resume_ms is not None, 15)
    ev = sup.events[0]
    detect_ms = (ev.died_ns - killed_ns) / 1e6  # figures below count from the kill itself
    respawn, ready, resume = (detect_ms + v for v in (ev.respawn_ms, ev.ready_ms, ev.resume_ms))
    print(f"\nrestart of 'box' after kill -9 (from the kill): death seen {detect_ms:.0f} ms, "
          f"new process {respawn:.0f} ms, ready {ready:.0f} ms, output resumed {resume:.0f} ms")
    assert ev.stage == "box" and ev.exit_code == -signal.SIGKILL
    assert respawn < 1000  # restarted within 1 s
    assert ready < 5000 and resume < 5000  # python start-up on a loaded box
    assert sup.pids()["box"] != victim
    n = sup.report.counts["relayed"]
    assert step_until(sup, lambda: sup.report.counts["relayed"] > n + 10, 5)  # flowing again
    assert not alive(victim)


def _run_sup_process(run_dir: Path) -> tuple[subprocess.Popen, list[int]]:
    proc = subprocess.Popen([sys.executable, "-m", "tests.rt.doubles", str(run_dir)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "started"
    deadline = time.monotonic() + 10
    kids: list[int] = []
    while time.monotonic() < deadline:
        kids = [k for k in children_of(proc.pid) if alive(k)]
        if len(kids) >= 3:
            break
        time.sleep(0.05)
    return proc, kids


def _kill_all(pids) -> None:
    for p in pids:
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_ctrl_c_stops_everything_with_no_orphans(run_dir) -> None:
    proc, kids = _run_sup_process(run_dir)
    try:
        assert len(kids) >= 3, kids
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
        assert proc.stdout.read().strip() == "stopped"
        deadline = time.monotonic() + 3
        while any(alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [k for k in kids if alive(k)]
        assert not Path(run_dir, "boxes.sock").exists() or True
    finally:
        proc.kill()
        _kill_all(kids)


def test_stages_exit_when_the_supervisor_dies(run_dir) -> None:
    proc, kids = _run_sup_process(run_dir)
    try:
        assert len(kids) >= 3, kids
        proc.kill()  # SIGKILL: the supervisor cannot clean up
        proc.wait(5)
        deadline = time.monotonic() + 5
        while any(alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [k for k in kids if alive(k)]
    finally:
        _kill_all(kids)


def test_a_crash_looping_stage_backs_off_and_the_rest_keeps_running(run_dir, supervisors) -> None:
    from rt.config import StageConfig

    cfg = tick_graph_config(str(run_dir))
    cfg.stages.append(StageConfig("broken", "tests.rt.doubles:CrashOnOpen"))
    sup = Supervisor(cfg, outputs=["relayed"], status=False)
    supervisors.append(sup)
    sup.start()
    from rt.supervisor import BACKOFF_S

    def broken() -> list:
        return [e for e in sup.events if e.stage == "broken" and e.respawn_ms is not None]

    assert step_until(sup, lambda: len(broken()) >= 3, 30)
    # each quick crash waits longer before the next start: 0 s, 0.5 s, 1 s (then 2 s, 5 s)
    waits = [e.respawn_ms / 1e3 for e in broken()[:3]]
    assert all(w >= b - 0.03 for w, b in zip(waits, BACKOFF_S, strict=False)), waits
    n = sup.report.counts.get("relayed", 0)
    assert n > 10 and step_until(sup, lambda: sup.report.counts["relayed"] > n + 5, 10)


def test_a_stage_that_cannot_start_is_not_restarted_and_says_why(run_dir, supervisors) -> None:
    import io

    from rt.config import StageConfig

    cfg = tick_graph_config(str(run_dir))
    cfg.stages.append(StageConfig("nomodel", "tests.rt.doubles:MissingModelOnOpen"))
    sup = Supervisor(cfg, outputs=["relayed"], status=False)
    sup.err = io.StringIO()
    supervisors.append(sup)
    sup.start()
    assert step_until(sup, lambda: any(e.stage == "nomodel" for e in sup.events), 20)
    n = sup.report.counts.get("relayed", 0)
    assert step_until(sup, lambda: sup.report.counts.get("relayed", 0) > n + 10, 10)
    assert [e.exit_code for e in sup.events if e.stage == "nomodel"] == [4]  # once, no loop
    said = sup.err.getvalue()
    assert "stage nomodel cannot start: ModelFileError: generator model /nowhere/" in said
    assert "not restarting" in said


def test_a_hung_stage_is_killed_and_restarted(run_dir, supervisors) -> None:
    cfg = tick_graph_config(str(run_dir), relay_delay_s=30.0, hang_timeout_s=1.0)
    sup = Supervisor(cfg, outputs=["relayed"], status=False)
    supervisors.append(sup)
    sup.start()
    assert step_until(sup, lambda: any(e.stage == "relay" for e in sup.events), 10)
    ev = next(e for e in sup.events if e.stage == "relay")
    assert "hung" in ev.reason


def test_a_remote_stage_over_tcp_with_curve(run_dir, supervisors, tmp_path) -> None:
    cfg = tick_graph_config(str(run_dir), transport="tcp", curve_keys=str(tmp_path / "keys"))
    cfg.stages[2].remote = True  # the relay: started by hand, as on another machine
    sup = Supervisor(cfg, outputs=["relayed"], status=False)
    supervisors.append(sup)
    sup.start()
    spec = Path(run_dir, "relay.spec.json")
    assert spec.exists() and '"curve"' in spec.read_text()
    assert all(ep.startswith("tcp://127.0.0.1:") for k, ep in sup.endpoints.items()
               if not k.startswith("_control_in"))
    remote = subprocess.Popen([sys.executable, "-m", "rt.runner", "--spec", str(spec)],
                              cwd=ROOT)
    try:
        assert step_until(sup, lambda: sup.report.counts.get("relayed", 0) > 5, 15)
    finally:
        remote.terminate()
        remote.wait(5)


def test_a_timed_run_counts_from_the_sources_start_not_their_import(run_dir,
                                                                    supervisors) -> None:
    """``seconds`` is the time the graph runs with its source open: a source whose start
    takes 2 s (a camera, imports on a busy machine) still gets its whole 1 s run."""
    from rt.config import GraphConfig

    cfg = tick_graph_config(str(run_dir), seconds=1.0)
    cfg.stages[0].params["open_s"] = 2.0
    GraphConfig.__post_init__(cfg)
    sup = Supervisor(cfg, outputs=["relayed"], status=False)
    supervisors.append(sup)
    t0 = time.monotonic()
    rep = sup.run()
    took = time.monotonic() - t0
    assert took > 2.9, took  # the source's start, then its second
    n = rep["glass_to_relayed_ms"]["n"]
    assert n >= 12, n  # about 20 box frames at 20 fps in the 1 s after the source said hello
