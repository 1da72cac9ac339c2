"""``dancingbox bench faults``: ``kill -9`` every stage of a live run, then the supervisor.

Part 1 runs the demo graph (the synthetic scene, capture -> track -> box -> generator ->
publish, and the recorder) with the ZeroMQ API on, and a subscriber on the API as the
"user". Once skeletons flow, it sends SIGKILL to one stage at a time and measures, from the
kill: when the supervisor saw the death, when the new process started, when it said hello
(ready), and when output resumed -- for a stage on the skeleton's path, the first skeleton
*captured after the kill* that reaches the API; for the recorder, its first record in a new
segment. It then reads the recording back: readable (a clean end, or a torn tail that stops
the reader cleanly) and the gap the recorder's restart left.

Part 2 starts ``dancingbox demo`` as a child process, lets it run, and SIGKILLs the
supervisor itself. Its stages must all exit (no orphans); the recording must read back up
to the crash, losing at most the last second (the last skeleton recorded against the last
one the API delivered).

It prints a table and writes JSON (``--json``). Exit 0 when every check holds, 1 otherwise.

Example::

    dancingbox bench faults --json bench-faults.json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from bench.monitor import alive, children_of

STAGES = ("capture", "track", "generator", "publish", "record")  # the standard graph's
RESTART_GOAL_MS = 1000.0  # the issue: restarted within 1 s
LOSS_GOAL_MS = 1000.0  # a recording loses at most the last second


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stages", nargs="+", default=list(STAGES), choices=STAGES,
                   help="stages to kill, in order (default: all)")
    p.add_argument("--settle-s", type=float, default=3.0,
                   help="seconds of normal running between two kills (default 3)")
    p.add_argument("--timeout-s", type=float, default=20.0,
                   help="give up waiting for a stage to come back after this long (default 20)")
    p.add_argument("--supervisor-run-s", type=float, default=10.0,
                   help="part 2: seconds of skeletons before the supervisor is killed "
                   "(default 10)")
    p.add_argument("--no-supervisor-kill", action="store_true",
                   help="skip part 2 (kill -9 of the supervisor)")
    p.add_argument("--out", default=None,
                   help="folder for the recordings (default: a temporary folder, removed)")
    p.add_argument("--json", default="bench-faults.json", help="JSON report (default "
                   "bench-faults.json)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ApiWatch:
    """A subscriber on the ZeroMQ API: (arrival monotonic ns, frame_id, capture_ns) per frame."""

    def __init__(self, endpoint: str) -> None:
        import zmq

        from rt.publishers.zmq_api import decode_api

        self.frames: list[tuple[int, int, int]] = []
        self._stop = threading.Event()
        ctx = zmq.Context.instance()
        self.sock = ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.SUBSCRIBE, b"skeleton")
        self.sock.connect(endpoint)
        self._decode = decode_api
        self.thread = threading.Thread(target=self._loop, name="api-watch", daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            if self.sock.poll(50):
                body = self._decode(self.sock.recv_multipart())
                self.frames.append((time.monotonic_ns(), body["frame_id"], body["capture_ns"]))

    def first_captured_after(self, ns: int) -> int | None:
        """Arrival time of the first frame captured after ``ns`` (None: none yet)."""
        return next((t for t, _, c in list(self.frames) if c > ns), None)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        self.sock.close(0)


def _demo_graph(root: Path, api: str):  # noqa: ANN202 - (cfg, clicks)
    from rt.demo import scripted_clicks
    from rt.graph import add_graph_arguments, graph_config, standard_stages
    from rt.sources import camera_to_dict, synthetic_scene

    src = {"source": "synthetic", "preset": "humanoid6", "occluder": False}
    scene = synthetic_scene(src)
    clicks = scripted_clicks(scene)
    names = [w.split(":")[0] for w in clicks.split()]
    camera = camera_to_dict(scene.intrinsics, scene.world_from_camera)
    session = {"source": src, "camera": camera, "part_names": names, "clicks": clicks}
    stages = standard_stages(src, camera=camera, part_names=names, generator=True,
                             record={"root": str(root), "name": "faults", "session": session})
    p = argparse.ArgumentParser()
    add_graph_arguments(p)
    return graph_config(p.parse_args(["--api", api, "--quiet"]), stages), clicks


def _segments(folder: Path) -> list[Path]:
    return sorted(folder.glob("segment-*.dbrec"))


def _wait(cond, timeout_s: float, stop: threading.Event) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.is_set():
        if cond():
            return True
        time.sleep(0.005)
    return False


def _kill_one(sup, stage: str, api: ApiWatch, rec_dir: Path, timeout_s: float) -> dict:  # noqa: ANN001
    """SIGKILL ``stage`` and time its way back (ms from the kill)."""
    old = sup.pids().get(stage)
    if old is None:
        return {"stage": stage, "error": "not running"}
    n_events = len(sup.events)
    n_segments = len(_segments(rec_dir))
    killed = time.monotonic_ns()
    os.kill(old, signal.SIGKILL)
    ms = lambda ns: None if ns is None else round((ns - killed) / 1e6, 1)  # noqa: E731
    row: dict[str, Any] = {"stage": stage}
    back = _wait(lambda: len(sup.events) > n_events and sup.events[n_events].ready_ms
                 is not None, timeout_s, sup.stop_event)
    ev = sup.events[n_events] if len(sup.events) > n_events else None
    if ev is not None:
        row["death_seen_ms"] = ms(ev.died_ns)
        for key in ("respawn_ms", "ready_ms"):
            v = getattr(ev, key)
            row[key] = None if v is None else round(row["death_seen_ms"] + v, 1)
        row["reason"] = ev.reason
    if not back:
        row["error"] = "did not come back"
        return row
    if stage == "record":
        t = None
        if _wait(lambda: len(_segments(rec_dir)) > n_segments
                 and _segments(rec_dir)[-1].stat().st_size > 8, timeout_s, sup.stop_event):
            t = time.monotonic_ns()
        row["output_resumed_ms"] = ms(t)
        row["output"] = "new recording segment"
    else:
        _wait(lambda: api.first_captured_after(killed) is not None, timeout_s, sup.stop_event)
        row["output_resumed_ms"] = ms(api.first_captured_after(killed))
        row["output"] = "skeleton captured after the kill, at the API"
    row["new_pid"] = sup.pids().get(stage) not in (None, old)
    return row


def part1(args: argparse.Namespace, root: Path) -> dict[str, Any]:
    """Kill each stage of a live in-process run; the rows and the recording check."""
    from rt.control import clicks_to_messages
    from rt.live import run_graph

    api_ep = f"tcp://127.0.0.1:{free_port()}"
    cfg, clicks = _demo_graph(root, api_ep)
    cfg.seconds = 0.0
    rows: list[dict[str, Any]] = []
    out: dict[str, Any] = {"rows": rows}
    rec_dir = root / "faults"

    def killer(sup) -> None:  # noqa: ANN001 - rt.supervisor.Supervisor
        api = ApiWatch(api_ep)
        try:
            if not _wait(lambda: len(api.frames) > 40, 120, sup.stop_event):
                out["error"] = "no skeleton at the API within 120 s"
                return
            for stage in args.stages:
                sup.stop_event.wait(args.settle_s)
                row = _kill_one(sup, stage, api, rec_dir, args.timeout_s)
                rows.append(row)
                print(f"faults: kill -9 {stage}: " + ", ".join(
                    f"{k} {v}" for k, v in row.items() if k != "stage"), file=sys.stderr)
            sup.stop_event.wait(args.settle_s)
            out["api_frames"] = len(api.frames)
        finally:
            api.close()
            sup.stop_event.set()

    def on_start(sup) -> None:  # noqa: ANN001
        threading.Thread(target=killer, args=(sup,), daemon=True).start()

    report = run_graph(cfg, ["skeleton"], {}, initial=clicks_to_messages(clicks, 0),
                       quiet=True, on_start=on_start)
    out["restarts"] = len(report.get("restarts", []))
    out["recording"] = check_recording(rec_dir)
    return out


def check_recording(rec_dir: Path) -> dict[str, Any]:
    """Read a recording back: records, segments, a torn tail, and skeleton gaps (s)."""
    from rt.messages import SkeletonFrame
    from rt.recording import ReadReport, RecordingError, read_recording

    report = ReadReport()
    try:
        recs = list(read_recording(rec_dir, report))
    except RecordingError as e:
        return {"readable": False, "error": str(e)}
    skel = sorted(r.message.capture_ns for r in recs if isinstance(r.message, SkeletonFrame))
    gaps = sorted((b - a) / 1e9 for a, b in zip(skel, skel[1:], strict=False))[-3:]
    return {"readable": True, "records": len(recs), "segments": len(_segments(rec_dir)),
            "torn": report.torn, "skipped": report.skipped, "skeleton_records": len(skel),
            "last_skeleton_capture_ns": skel[-1] if skel else None,
            "largest_skeleton_gaps_s": [round(g, 2) for g in reversed(gaps)]}


def part2(root: Path, run_s: float = 10.0) -> dict[str, Any]:
    """SIGKILL a ``dancingbox demo`` supervisor; orphans and the recording up to the crash."""
    api_ep = f"tcp://127.0.0.1:{free_port()}"
    out_dir = root / "demo"
    cmd = [sys.executable, "-m", "rt.cli", "demo", "--seconds", "300", "--out", str(out_dir),
           "--api", api_ep, "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    api = ApiWatch(api_ep)
    res: dict[str, Any] = {}
    kids: list[int] = []
    try:
        stop = threading.Event()
        if not _wait(lambda: len(api.frames) > 20, 180, stop):
            res["error"] = "no skeleton at the API within 180 s"
            return res
        time.sleep(run_s)
        kids = [k for k in children_of(proc.pid) if alive(k)]
        last_api = api.frames[-1]
        killed = time.monotonic_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        gone = _wait(lambda: not any(alive(k) for k in kids), 10, stop)
        res["stages"] = len(kids)
        res["orphans"] = [k for k in kids if alive(k)]
        res["all_exited_ms"] = round((time.monotonic_ns() - killed) / 1e6, 1) if gone else None
        recs = sorted((out_dir / "recordings").glob("demo-*"))
        rec = check_recording(recs[-1]) if recs else {"readable": False, "error": "none"}
        res["recording"] = rec
        last_rec = rec.get("last_skeleton_capture_ns")
        res["lost_ms"] = (None if last_rec is None
                          else round(max(0, last_api[2] - last_rec) / 1e6, 1))
    finally:
        api.close()
        if proc.poll() is None:
            proc.kill()
        for k in kids:
            if alive(k):
                os.kill(k, signal.SIGKILL)
    return res


def verdicts(result: dict[str, Any]) -> list[tuple[str, bool]]:
    """(line, holds) for each goal."""
    out = []
    for row in result["part1"]["rows"]:
        ok = (not row.get("error") and row.get("respawn_ms") is not None
              and row["respawn_ms"] <= RESTART_GOAL_MS and row.get("output_resumed_ms")
              is not None)
        out.append((f"kill -9 {row['stage']}: restarted in {row.get('respawn_ms')} ms, "
                    f"output resumed in {row.get('output_resumed_ms')} ms", ok))
    rec = result["part1"]["recording"]
    out.append((f"recording after the stage kills: readable={rec.get('readable')}, "
                f"segments {rec.get('segments')}, torn tail {rec.get('torn')}",
                bool(rec.get("readable"))))
    p2 = result.get("part2")
    if p2 is not None:
        out.append((f"kill -9 supervisor: {p2.get('stages')} stages, orphans "
                    f"{p2.get('orphans')}, all exited in {p2.get('all_exited_ms')} ms",
                    not p2.get("error") and p2.get("orphans") == []))
        lost = p2.get("lost_ms")
        out.append((f"recording up to the supervisor's crash: readable="
                     f"{p2.get('recording', {}).get('readable')}, lost {lost} ms",
                    lost is not None and lost <= LOSS_GOAL_MS
                    and bool(p2["recording"].get("readable"))))
    return out


def print_table(result: dict[str, Any]) -> None:
    print("| stage killed | death seen | new process | ready | output resumed |")
    print("|---|---|---|---|---|")
    for r in result["part1"]["rows"]:
        print(f"| {r['stage']} | {r.get('death_seen_ms')} | {r.get('respawn_ms')} | "
              f"{r.get('ready_ms')} | {r.get('output_resumed_ms')} |")
    print("(ms from the kill)")
    for line, ok in verdicts(result):
        print(f"{'ok ' if ok else 'NOT'} {line}")


def run(args: argparse.Namespace) -> int:
    tmp = None
    if args.out:
        root = Path(args.out)
        root.mkdir(parents=True, exist_ok=True)
    else:
        root = Path(tempfile.mkdtemp(prefix="dbx-faults-"))
        tmp = root
    try:
        t0 = time.monotonic()
        result: dict[str, Any] = {"part1": part1(args, root / "recordings")}
        if not args.no_supervisor_kill:
            result["part2"] = part2(root, args.supervisor_run_s)
        result["wall_s"] = round(time.monotonic() - t0, 1)
        result["verdicts"] = [{"line": line, "holds": ok} for line, ok in verdicts(result)]
        Path(args.json).write_text(json.dumps(result, indent=1))
        print_table(result)
        print(f"wrote {args.json} ({result['wall_s']} s)")
        return 0 if all(v["holds"] for v in result["verdicts"]) else 1
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
