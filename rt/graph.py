"""The standard live graph, and the command-line flags that shape it.

::

    capture --video--> track --boxes (20 fps)--> generator --skeleton--> publish
                         |--boxes_cam, tracks, masks  (absent without a model)
    record <-- video, masks, tracks, boxes_cam, boxes, skeleton, control      (when recording)

The track stage (kind ``track_boxes``) also resamples its camera-rate boxes onto the
generator's 20 fps grid, which a separate ``box`` stage did before: on a 2-core machine every
process on the way to the skeleton is one more wake-up to wait for, and one more message hop.
It skips the camera frames the grid does not need (two in three are processed at 30 fps in),
and tracks frames whose long side is above 640 px downscaled to it (``--track-max-side``;
clicks, tracks and masks stay in the camera's pixels). The capture stage passes on at most
30 frames a second (``--capture-max-fps``, :data:`CAPTURE_MAX_FPS`): of a faster camera the
track stage would use no more frames, and the others would only cost conversion and copies.
A ``--config`` that defines its own ``box`` stage gets the plain ``track`` kind instead.

Sockets (ipc in a private run dir, or tcp on 127.0.0.1 with ``--transport tcp``): one PUB
per stream (``video.sock``, ``boxes_cam.sock``, ``tracks.sock``, ``masks.sock``,
``boxes.sock``, ``skeleton.sock``), the supervisor's ``_stats.sock`` (PULL, stage reports)
and ``_control.sock`` (XPUB, control to stages), and the UI control endpoint
(``control-in.sock`` or ``--control``; see :mod:`rt.control`).
"""

from __future__ import annotations

import argparse
from typing import Any

from rt.config import ConfigError, GraphConfig, StageConfig, load_config


def add_graph_arguments(p: argparse.ArgumentParser) -> None:
    """Flags shared by ``live`` and ``demo``: transport, security, control, output."""
    p.add_argument("--seconds", type=float, default=None,
                   help="stop after this many seconds (default: until Ctrl-C or the source ends)")
    p.add_argument("--config", help="graph configuration TOML (see rt/config.py); flags given "
                   "on the command line override it")
    p.add_argument("--transport", choices=("ipc", "tcp"), default=None,
                   help="stage links: ipc (one machine, default) or tcp")
    p.add_argument("--host", default=None,
                   help="tcp: address to bind (default 127.0.0.1; others need --allow-remote)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow binding addresses reachable from other machines")
    p.add_argument("--curve-keys", metavar="DIR", default=None,
                   help="encrypt and authenticate links with ZeroMQ CURVE keys kept in DIR "
                   "(curve_keys.toml, created if missing; copy it to remote stages)")
    p.add_argument("--control", metavar="ENDPOINT", default=None,
                   help="UI control endpoint (ZeroMQ REQ/ROUTER, e.g. tcp://127.0.0.1:5590); "
                   "default ipc://<run dir>/control-in.sock")
    p.add_argument("--json", metavar="OUT", help="write the latency report as JSON to OUT")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--no-depth", action="store_true",
                   help="ignore the source's depth (monocular capture)")
    p.add_argument("--model-dir", default=None,
                   help="generator model folder (default models/weights/generator)")
    p.add_argument("--text", default=None, help="text prompt for the motion model")
    p.add_argument("--vmc", metavar="HOST:PORT", nargs="?", const="127.0.0.1:39539",
                   type=vmc_address, default=None,
                   help="send the skeleton to a game engine over the VMC protocol (OSC/UDP; "
                   "--vmc alone: 127.0.0.1:39539)")
    p.add_argument("--vmc-rate", type=float, default=60.0, metavar="HZ",
                   help="VMC send rate, the receiver's frame rate (default 60)")
    p.add_argument("--vmc-mode", choices=("interpolate", "extrapolate", "hold"),
                   default="interpolate",
                   help="how VMC fills the frames between the 20 fps poses: interpolate "
                   "(smooth, +50 ms), extrapolate (no added delay, overshoots) or hold")
    p.add_argument("--api", metavar="ENDPOINT", nargs="?", const="tcp://127.0.0.1:5599",
                   default=None,
                   help="publish the skeleton on a ZeroMQ PUB socket for custom clients "
                   "(msgpack schema v1, see README; --api alone: tcp://127.0.0.1:5599)")
    p.add_argument("--window-delay", type=int, default=None, metavar="FRAMES",
                   help="look-ahead of the capture's sliding box window in camera frames "
                   "(default: capture.window's, 0: causal, boxes leave with their frame; "
                   "each frame of look-ahead adds 33 ms at 30 fps)")
    p.add_argument("--track-every-frame", action="store_true",
                   help="track every camera frame (default: only the frames the 20 fps box "
                   "grid needs, two in three at 30 fps, which leaves the CPU time of the "
                   "third to the generator; every frame tracks fast motion better when the "
                   "CPU has room for it)")
    p.add_argument("--track-max-side", type=int, default=None, metavar="PX",
                   help="track camera frames whose long side is above PX downscaled to it "
                   "(default 640: a 1280x720 camera costs the track stage what a 640x480 one "
                   "does; 0: track the native frames)")
    p.add_argument("--capture-max-fps", type=float, default=None, metavar="FPS",
                   help=f"pass on at most FPS camera frames a second (default "
                   f"{CAPTURE_MAX_FPS:g}: the track stage uses at most the frames its 20 fps "
                   "box grid needs, and a faster camera's other frames would only cost "
                   "conversion and copies; those left out are counted as source_limited; "
                   "0: every frame)")
    from rt.web.launch import add_web_arguments

    add_web_arguments(p)  # --web [HOST:]PORT, --https [DIR]: the web preview (rt/web)


def vmc_address(text: str) -> str:
    """argparse type of ``--vmc``: a valid ``HOST:PORT`` (normalised), or a clear error."""
    from rt.publishers.vmc import parse_host_port

    try:
        host, port = parse_host_port(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def publish_params(args: argparse.Namespace) -> dict[str, Any]:
    """The publish stage's VMC / API params from the flags (empty when neither is on); a
    TransportError for an ``--api`` endpoint that is malformed or remote without
    ``--allow-remote``, a ConfigError for a ``--vmc-rate`` out of range."""
    from rt.transport import check_bind

    out: dict[str, Any] = {}
    if getattr(args, "vmc", None):
        if not 1.0 <= args.vmc_rate <= 240.0:
            raise ConfigError(f"--vmc-rate {args.vmc_rate:g}: expected 1 to 240 Hz")
        out.update(vmc=args.vmc, vmc_rate=args.vmc_rate, vmc_mode=args.vmc_mode)
    if getattr(args, "api", None):
        allow = bool(getattr(args, "allow_remote", False))
        keys = getattr(args, "curve_keys", None)
        check_bind(args.api, allow, curve=bool(keys))
        out.update(api=args.api, allow_remote=allow)
        if keys:
            out["curve_keys"] = keys  # a remote API socket is a CURVE server
    return out


#: The generator's box rate: the grid the track stage resamples to.
BOX_FPS = 20.0
#: The capture stage's rate cap (param ``max_fps``, ``--capture-max-fps``): 1.5 x the box
#: grid, so the track stage still picks the frame at or just after each grid instant (two in
#: three) while a 60 fps camera's other frames are left out at the source. Measured at
#: 1280x720 @ 60 (``bench latency --overload``): see bench/RESULTS.md.
CAPTURE_MAX_FPS = 30.0
#: CPU priority of the recorder (``nice``): below the stages on the way to the skeleton.
RECORD_NICE = 5
#: Seconds the recorder may spend at stop on what still waits in its inputs (the supervisor
#: allows a stage 3 s to exit).
RECORD_DRAIN_S = 2.0


def standard_stages(source: dict[str, Any], *, camera: dict[str, Any] | None,
                    part_names: list[str], generator: bool, model_dir: str | None = None,
                    record: dict[str, Any] | None = None, bvh: str | None = None,
                    depth: bool = True, window_delay: int | None = None,
                    every_frame: bool = False, max_side: int | None = None,
                    max_fps: float | None = None) -> list[StageConfig]:
    track: dict[str, Any] = {"camera": camera, "part_names": part_names, "use_depth": depth,
                             "fps": BOX_FPS, "skip": not every_frame}
    if window_delay is not None:
        track["window_delay"] = window_delay
    if max_side is not None:  # rt.stages.track_stage.MAX_SIDE otherwise
        track["max_side"] = max_side
    stages = [
        StageConfig("capture", "capture", {
            **source, "depth": depth, "realtime": True,
            "max_fps": CAPTURE_MAX_FPS if max_fps is None else max_fps}),
        # the box stage's resampling runs in the track process (kind track_boxes), which
        # also skips the camera frames the 20 fps grid does not need (rt.stages.track_stage)
        StageConfig("track", "track_boxes", track),
    ]
    if generator:
        stages.append(StageConfig("generator", "generator", {
            "part_names": part_names, **({"model_dir": model_dir} if model_dir else {})}))
        stages.append(StageConfig("publish", "publish", {"bvh": bvh} if bvh else {}))
    if record is not None:
        # off the latency path: on a 2-core machine the recorder's JPEG encoding and writes
        # take only the CPU time the capture -> skeleton stages leave (rt.runner, ``nice``)
        # ...and at the end it writes what still waits in its inputs (``drain_s``)
        stages.append(StageConfig("record", "record", {"nice": RECORD_NICE,
                                                       "drain_s": RECORD_DRAIN_S, **record}))
    return stages


def _plain_track(stage: StageConfig) -> StageConfig:
    """The standard track stage without its resampling (a config brings a box stage)."""
    if stage.kind != "track_boxes":
        return stage
    params = {k: v for k, v in stage.params.items() if k not in ("fps", "skip")}
    return StageConfig(stage.name, "track", params, stage.remote, stage.restart)


def graph_config(args: argparse.Namespace, stages: list[StageConfig]) -> GraphConfig:
    """The TOML config (if any) with the flags applied on top, and ``stages`` for every stage
    the config does not define itself."""
    cfg = load_config(args.config) if getattr(args, "config", None) else GraphConfig()
    have = {s.name for s in cfg.stages}
    own_boxes = any(s.kind == "box" for s in cfg.stages)
    cfg.stages = [*cfg.stages, *(_plain_track(s) if own_boxes else s for s in stages
                                 if s.name not in have)]
    for flag, attr in (("transport", "transport"), ("host", "host"),
                       ("curve_keys", "curve_keys"), ("control", "control")):
        value = getattr(args, flag, None)
        if value:
            setattr(cfg, attr, value)
    if getattr(args, "allow_remote", False):
        cfg.allow_remote = True
    if getattr(args, "seconds", None) is not None:
        cfg.seconds = float(args.seconds)
    extra = publish_params(args)
    if extra:
        publish = cfg.stage("publish")
        if publish is None:
            import sys

            print("--vmc/--api: no skeleton to publish (no generator stage)", file=sys.stderr)
        else:
            publish.params = {**publish.params, **extra}
    GraphConfig.__post_init__(cfg)
    return cfg


def print_summary(report: dict[str, Any], outputs: list[str], unavailable: dict[str, str],
                  out=None) -> None:  # noqa: ANN001 - a text stream
    """The human summary at exit: the headline latency line(s), fps, drops, restarts."""
    import sys

    out = out or sys.stdout
    for name in outputs:
        s = report.get(f"glass_to_{name}_ms")
        if name in unavailable or s is None:
            continue
        print(f"glass-to-{name} ms: p50 {s['p50']:.1f} p95 {s['p95']:.1f} p99 {s['p99']:.1f} "
              f"max {s['max']:.1f} (n={s['n']})", file=out)
    for name, why in unavailable.items():
        print(f"glass-to-{name} latency: unavailable ({why})", file=out)
    stages = report.get("stages_ms", {})
    if stages:
        print("per stage ms (p50/p95): " + ", ".join(
            f"{k} {v['p50']:.1f}/{v['p95']:.1f}" for k, v in stages.items() if v["n"]),
            file=out)
    cpu = report.get("cpu_ms", {})
    work = report.get("proc_ms", {})
    if work:
        print("processing per message ms, wall (CPU) p50/p95: " + ", ".join(
            f"{k} {v['p50']:.1f}/{v['p95']:.1f} ({cpu[k]['p50']:.1f}/{cpu[k]['p95']:.1f})"
            if k in cpu and cpu[k]["n"] else f"{k} {v['p50']:.1f}/{v['p95']:.1f}"
            for k, v in work.items() if v["n"]), file=out)
    wait = report.get("wait_ms", {})
    if wait:
        print("queued before processing ms (p50/p95; from the stage before's publication): "
              + ", ".join(f"{k} {v['p50']:.1f}/{v['p95']:.1f}" for k, v in wait.items()
                          if v["n"]), file=out)
    for stage, steps in report.get("steps_ms", {}).items():
        print(f"{stage} steps ms (p50/p95): " + ", ".join(
            f"{k} {v['p50']:.1f}/{v['p95']:.1f}" for k, v in steps.items() if v["n"]),
            file=out)
    fps = report.get("fps", {})
    if fps:
        print("fps: " + ", ".join(f"{k} {v:.1f}" for k, v in fps.items()), file=out)
    drops = report.get("drops", {})
    print("drops: " + (", ".join(f"{s} {d}" for s, d in drops.items() if d) or "none"),
          file=out)
    skipped = report.get("skipped", {})
    if skipped:
        print("skipped (camera frames the 20 fps box grid does not need, not processed): "
              + ", ".join(f"{s} {n}" for s, n in skipped.items()), file=out)
    for ev in report.get("restarts", []):
        print(f"restart: {ev['stage']} ({ev['reason']}): process {ev['respawn_ms']} ms, "
              f"ready {ev['ready_ms']} ms, output resumed {ev['resume_ms']} ms", file=out)
