"""``dancingbox bench vmc``: what re-timing the 20 fps skeleton to a 60 Hz VMC receiver costs.

The motion model publishes a pose every 50 ms; a VMC receiver renders at 60 Hz. Each mode of
:class:`rt.publishers.pose_clock.PoseClock` is run on a simulated stream: a known smooth motion
(every joint swinging about its own axis at 0.4-1.6 Hz, up to 60 degrees, the root walking a 1
m circle at 0.25 Hz; or ``--bvh FILE``, any canonical-skeleton BVH at a high frame rate)
sampled at 20 fps (``--noise-deg``: plus per-frame rotation noise), frames arriving
``--latency-ms`` after their capture instant plus exponential jitter (``--jitter-ms`` mean),
the receiver ticking at ``--rate`` Hz (8 tick phases pooled). Per tick:

* ``lag_ms``: how far the shown pose trails the newest instant the pipeline could show
  (``now - pipeline latency``): the latency the mode adds;
* ``err_mm``: mean joint position error against the true pose at that newest instant (what
  the user should see: lag and interpolation error together);
* ``shape_mm``: error against the true pose at the instant shown (interpolation error alone);
* ``encode_us``: time to build and bundle the VMC datagrams of one pose.

Prints median / p95 per mode and writes ``--json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from models.geometry import axis_angle_to_matrix, matrix_to_quat, quat_slerp, quat_to_matrix
from models.skeleton import CANONICAL, NUM_JOINTS, REST_PELVIS_HEIGHT
from rt.messages import SkeletonFrame
from rt.publishers.osc import pack_bundles
from rt.publishers.pose_clock import MODES, Pose, PoseClock
from rt.publishers.vmc import pose_to_vmc

PHASES = 8  # receiver tick phases pooled (60 Hz is 3 x 20 fps: one phase would be locked)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=20.0, help="simulated stream length")
    p.add_argument("--rate", type=float, default=60.0, help="receiver rate, Hz")
    p.add_argument("--latency-ms", type=float, default=80.0,
                   help="pipeline latency from capture to a frame's arrival")
    p.add_argument("--jitter-ms", type=float, default=5.0,
                   help="mean of the exponential arrival jitter added to every frame")
    p.add_argument("--noise-deg", type=float, default=0.0,
                   help="per-frame rotation noise of the published frames (the generator's "
                   "frame-to-frame jitter), degrees std per joint")
    p.add_argument("--bvh", default=None,
                   help="ground-truth motion from a canonical-skeleton BVH (default: synthetic)")
    p.add_argument("--seed", type=int, default=0, help="jitter and motion seed")
    p.add_argument("--json", default=None, help="write the figures here")


class Truth:
    """A motion known at any time t (s): root (3,), local rotations (22, 4)."""

    def __init__(self, seed: int, bvh: str | None) -> None:
        rng = np.random.default_rng(seed)
        self.axes = rng.standard_normal((NUM_JOINTS, 3))
        self.axes /= np.linalg.norm(self.axes, axis=1, keepdims=True)
        self.freq = rng.uniform(0.4, 1.6, NUM_JOINTS)
        self.amp = np.radians(rng.uniform(10, 60, NUM_JOINTS))
        self.phase = rng.uniform(0, 2 * np.pi, NUM_JOINTS)
        self.motion = None
        if bvh:
            from models.bvh import read_bvh

            m = read_bvh(bvh)
            self.motion = (m.fps, matrix_to_quat(m.local_rot), m.root_translation)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if self.motion is not None:
            fps, q, root = self.motion
            x = min(max(t * fps, 0.0), len(q) - 1.001)
            i, a = int(x), x - int(x)
            return root[i] + a * (root[i + 1] - root[i]), quat_slerp(q[i], q[i + 1], a)
        ang = self.amp * np.sin(2 * np.pi * self.freq * t + self.phase)
        q = matrix_to_quat(axis_angle_to_matrix(self.axes * ang[:, None]))
        w = 2 * np.pi * 0.25 * t
        return np.array([np.cos(w), REST_PELVIS_HEIGHT, np.sin(w)]), q


def _pos(root: np.ndarray, q: np.ndarray) -> np.ndarray:
    return CANONICAL.fk(quat_to_matrix(q), root)[0]


def simulate(mode: str, truth: Truth, args: argparse.Namespace) -> dict[str, list[float]]:
    rng = np.random.default_rng(args.seed)
    lat_ns = int(args.latency_ms * 1e6)
    frames = []
    for k in range(int(args.seconds * 20)):
        c = 10**9 + k * 50_000_000
        root, q = truth(c / 1e9)
        if args.noise_deg > 0:
            wobble = np.radians(args.noise_deg) * rng.standard_normal((NUM_JOINTS, 3))
            q = matrix_to_quat(quat_to_matrix(q) @ axis_angle_to_matrix(wobble))
        arrival = c + lat_ns + int(rng.exponential(args.jitter_ms) * 1e6)
        frames.append((arrival, SkeletonFrame(
            frame_id=k, capture_ns=c, positions=_pos(root, q).astype(np.float32),
            rotations=q.astype(np.float32), root_translation=root.astype(np.float32),
            foot_contacts=np.zeros(4, bool))))
    frames.sort(key=lambda f: f[0])
    out: dict[str, list[float]] = {"lag_ms": [], "err_mm": [], "shape_mm": [], "encode_us": []}
    period = 1e9 / args.rate
    for phase in np.arange(PHASES) / PHASES * period:  # receiver clocks are not phase-locked
        clock = PoseClock(mode)
        nxt = 0
        ticks = np.arange(frames[0][0] + 10**9 + phase, frames[-1][0], period).astype(np.int64)
        for now in ticks:  # from 1 s on (the latency estimate has settled)
            while nxt < len(frames) and frames[nxt][0] <= now:
                clock.push(frames[nxt][1], frames[nxt][0])
                nxt += 1
            _measure(clock.sample(int(now)), int(now), lat_ns, truth, out)
    return out


def _measure(pose: Pose, now: int, lat_ns: int, truth: Truth,
             out: dict[str, list[float]]) -> None:
    ideal_ns = now - lat_ns
    t0 = time.perf_counter()
    pack_bundles(pose_to_vmc(pose.root, pose.rotations, 0.0))
    out["encode_us"].append((time.perf_counter() - t0) * 1e6)
    shown = _pos(pose.root, pose.rotations)
    out["lag_ms"].append((ideal_ns - pose.motion_ns) / 1e6)
    out["err_mm"].append(1e3 * float(np.linalg.norm(
        shown - _pos(*truth(ideal_ns / 1e9)), axis=1).mean()))
    out["shape_mm"].append(1e3 * float(np.linalg.norm(
        shown - _pos(*truth(pose.motion_ns / 1e9)), axis=1).mean()))


def run(args: argparse.Namespace) -> int:
    truth = Truth(args.seed, args.bvh)
    rows = {}
    print(f"VMC re-timing: 20 fps -> {args.rate:g} Hz, latency {args.latency_ms:g} ms + "
          f"exp jitter {args.jitter_ms:g} ms, noise {args.noise_deg:g} deg, {args.seconds:g} s, "
          f"{'BVH ' + args.bvh if args.bvh else 'synthetic motion'}")
    print(f"{'mode':12s} {'lag ms p50/p95':>16s} {'err mm p50/p95':>16s} "
          f"{'shape mm p50/p95':>18s} {'encode us p50/p95':>19s}")
    for mode in MODES:
        r = simulate(mode, truth, args)
        rows[mode] = {f"{k}_{s}": round(float(np.percentile(v, q)), 3)
                      for k, v in r.items() for s, q in (("p50", 50), ("p95", 95))}
        rows[mode]["ticks"] = len(r["lag_ms"])
        print(f"{mode:12s} " + " ".join(
            f"{rows[mode][k + '_p50']:>8.1f}/{rows[mode][k + '_p95']:<7.1f}"
            for k in ("lag_ms", "err_mm", "shape_mm", "encode_us")))
    if args.json:
        Path(args.json).write_text(json.dumps({"config": vars(args), "modes": rows}, indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))
