"""``dancingbox live``: run the live graph on a camera, file, RGB-D folder or the synthetic scene.

Examples::

    dancingbox live --source webcam --clicks "head:320,120 body:330,260" --seconds 60
    dancingbox live --source file --path clip.mp4 --clicks "..." --record take1
    dancingbox live --source synthetic --stdin          # type 'clicks ...', 'reset', 'quit'

Clicks come from ``--clicks`` (frame 0), the stdin commands of :data:`rt.control.COMMAND_HELP`
(``--stdin``) or the control endpoint (printed at start; the web page uses it). The status
line (stderr, at most once a second) shows fps, recent glass-to-output latency and drops;
the summary at exit prints p50/p95/p99 and ``--json OUT`` writes the whole report.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from rt.graph import add_graph_arguments, graph_config, print_summary, standard_stages

SOURCE_CHOICES = ("webcam", "file", "rgbd", "webrtc", "synthetic")


def add_source_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", choices=SOURCE_CHOICES, default="synthetic",
                   help="frame source (default synthetic: the built-in puppet scene)")
    p.add_argument("--path", help="file: a video file or image folder; rgbd: a recording folder")
    p.add_argument("--device", default="0", help="webcam: OpenCV index or URL (default 0)")
    p.add_argument("--width", type=int, default=None, help="webcam/synthetic frame width")
    p.add_argument("--height", type=int, default=None, help="webcam/synthetic frame height")
    p.add_argument("--fps", type=float, default=None, help="webcam/synthetic frame rate")
    p.add_argument("--loop", action="store_true", help="file: start again at the end")
    p.add_argument("--preset", default="humanoid6",
                   help="synthetic: puppet preset (humanoid6, upper4, box1)")
    p.add_argument("--occluder", action="store_true", help="synthetic: a hand sweeps over")


def source_params(args: argparse.Namespace) -> dict[str, Any]:
    p: dict[str, Any] = {"source": args.source}
    for key in ("path", "width", "height", "fps"):
        if getattr(args, key, None) is not None:
            p[key] = getattr(args, key)
    if args.source == "webcam":
        p["device"] = args.device
    if args.source == "file":
        p["loop"] = bool(args.loop)
    if args.source == "synthetic":
        p.update(preset=args.preset, occluder=bool(args.occluder))
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_source_arguments(p)
    p.add_argument("--clicks", default=None,
                   help="part clicks on frame 0: 'head:120,80 body:150,200;160,210 "
                   "[ground:x,y]' (pixels; more points of a part joined by ';')")
    p.add_argument("--stdin", action="store_true",
                   help="read control commands from stdin (clicks, text, reset, key, record, "
                   "quit)")
    p.add_argument("--record", metavar="NAME", default=None,
                   help="record the session into RECORD_ROOT/NAME from the start")
    p.add_argument("--record-root", default="recordings",
                   help="folder for recordings (default ./recordings)")
    p.add_argument("--bvh", default=None, help="write the skeleton stream to this BVH at exit")
    add_graph_arguments(p)
    from capture.calibration import add_intrinsics_argument

    add_intrinsics_argument(p)


def generator_status(model_dir: str | None) -> str | None:
    from rt.stages.generator_stage import availability

    return availability(model_dir)


def run_graph(cfg, outputs: list[str], unavailable: dict[str, str], *,  # noqa: ANN001
              initial: list, quiet: bool, stdin: bool = False,
              on_start=None) -> dict[str, Any]:  # noqa: ANN001
    """Run a graph with signal handling (and the stdin control reader); returns the report."""
    from rt.control import COMMAND_HELP, CommandError, parse_command
    from rt.supervisor import Supervisor

    sup = Supervisor(cfg, outputs=outputs, unavailable=unavailable, status=not quiet,
                     initial_controls=initial)
    old = {s: signal.signal(s, lambda *_: sup.stop_event.set())
           for s in (signal.SIGINT, signal.SIGTERM)}

    def read_stdin() -> None:
        print(COMMAND_HELP, file=sys.stderr)
        for line in sys.stdin:
            try:
                msgs = parse_command(line)
            except CommandError as e:
                print(f"control: {e}", file=sys.stderr)
                continue
            if msgs is None:
                sup.stop_event.set()
                return
            for m in msgs:
                sup.submit(m)

    try:
        try:
            sup.start()
        except BaseException:
            sup.shutdown()  # stages already started must not outlive a failed start
            raise
        print(f"control endpoint: {sup.endpoints['_control_in']}", file=sys.stderr)
        if on_start is not None:
            on_start(sup)
        if stdin:
            threading.Thread(target=read_stdin, name="stdin-control", daemon=True).start()
        return sup.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run(args: argparse.Namespace) -> int:
    from capture.prompts import PromptError, parse_clicks
    from rt.config import ConfigError
    from rt.control import CommandError, clicks_to_messages
    from rt.messages import MessageError, TextPrompt
    from rt.sources import SourceConfigError, intrinsics_camera, known_camera
    from rt.transport import TransportError

    src = source_params(args)
    try:
        names = parse_clicks(args.clicks).names if args.clicks else []
        initial = clicks_to_messages(args.clicks, 0) if args.clicks else []
        if args.text:
            initial.append(TextPrompt(control_id=0, text=args.text))
        camera = intrinsics_camera(args.intrinsics, known_camera(src))
    except (PromptError, CommandError, SourceConfigError, MessageError) as e:
        print(f"dancingbox live: {e}", file=sys.stderr)
        return 2
    if args.source == "webrtc" and not args.web:
        print("dancingbox live: --source webrtc is the web page's camera: add --web PORT",
              file=sys.stderr)
        return 2
    if args.source not in ("synthetic", "webrtc"):  # fail now on a bad path/source
        from rt.sources import build_source

        try:
            build_source(src)
        except SourceConfigError as e:
            print(f"dancingbox live: {e}", file=sys.stderr)
            return 2
    why = generator_status(args.model_dir)
    session = {"source": src, "camera": camera, "part_names": names}
    record = {"root": args.record_root, "session": session,
              **({"name": args.record} if args.record else {})}
    stages = standard_stages(src, camera=camera, part_names=names, generator=why is None,
                             model_dir=args.model_dir, record=record, bvh=args.bvh,
                             depth=not args.no_depth, window_delay=args.window_delay,
                             every_frame=args.track_every_frame,
                             max_side=getattr(args, "track_max_side", None),
                             max_fps=getattr(args, "capture_max_fps", None))
    unavailable = {} if why is None else {"skeleton": why}
    outputs = ["skeleton"] if why is None else ["boxes"]
    from rt.web.launch import WebError, web_from_args

    try:
        web = web_from_args(args, names=names, camera=camera, source=args.source,
                            record_root=args.record_root)
    except WebError as e:
        print(f"dancingbox live: {e}", file=sys.stderr)
        return 2
    try:
        cfg = graph_config(args, web.adapt_stages(stages) if web else stages)
        report = run_graph(cfg, outputs, unavailable, initial=initial, quiet=args.quiet,
                           stdin=args.stdin, on_start=web.attach if web else None)
    except (ConfigError, TransportError) as e:
        print(f"dancingbox live: {e}", file=sys.stderr)
        return 2
    finally:
        if web is not None:
            web.stop()
    print_summary(report, outputs, unavailable)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0
