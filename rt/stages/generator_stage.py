"""Generator stage: ``boxes`` (20 fps) -> ``skeleton`` (SkeletonFrame), via the streaming
motion model of :mod:`models.inference` on onnxruntime (torch-free).

Interface expected from the generator object (``models.inference.StreamingGenerator``)::

    gen = StreamingGenerator.load(model_dir)        # raises when files are missing/bad
    gen.push(frame_id, capture_ns, corners (K, 8, 3) f32 world m, valid (K,) bool)
        -> list of outputs with .frame_id, .capture_ns, .positions (22, 3),
           .rotations (22, 4) local unit quaternions (w, x, y, z), .root (3,), .contacts (4,)
    gen.set_text(embedding (384,) f32 | None)       # from models.text_encoder
    gen.reset()

Each output answers one pushed box frame (by ``frame_id`` and ``capture_ns``); the
SkeletonFrame copies that box frame's ``capture_ns`` and stamps, so glass-to-skeleton
includes any frames the generator holds back (its ``hop``).

The generator needs every frame of its 20 fps timeline, so the input policy is ``all``; to
keep latency bounded anyway, box frames that waited more than ``max_age_ms`` since the stage
before published them (their last stamp; since capture when they carry none) are dropped and
counted (``dropped_stale``), and live, the frames that arrive together (a backlog after a slow
window) are queued with ``push(..., generate=False)`` and answered by one window in ``tick``
(``gen.flush()``; counters ``pushed`` frames in, ``windows`` generated) instead of one window
each. When the model files are absent or unusable (not ONNX, wrong inputs/outputs, a bad
normaliser), :func:`availability` says so, naming the file, and the graph leaves this stage
out (skeleton latency is then reported as unavailable); there is no stand-in generator.

Bad inputs: a text prompt the encoder refuses (over ``MAX_TEXT_CHARS``) or cannot embed is
logged and counted (``text_refused``) and the previous prompt stays; a prompt longer than the
text model's token window is used cut to that window, with a logged warning. A skeleton frame
that comes out non-finite is never published (``nonfinite_skeletons``, logged the first few
times, then every 100th).

Params: ``model_dir`` (default ``models/weights/generator``), ``factory`` (``module:attr``
of a callable ``(model_dir) -> generator``; default ``models.inference:StreamingGenerator.load``),
``max_age_ms`` (250), ``part_names`` (the clicked names, indexed by the box frames'
``part_ids``: names such as ``arm_l`` / ``right leg`` tell the generator which boxes are left
and right parts, ``gen.set_sides``, :mod:`models.sides`).
"""

from __future__ import annotations

import importlib
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from rt.messages import BoxFrame, ControlMessage, DataMessage, Reset, SkeletonFrame, TextPrompt
from rt.worker import Emit, Input, Worker, WorkerContext

DEFAULT_FACTORY = "models.inference:StreamingGenerator.load"
REQUIRED_FILES = ("generator.onnx", "normalizer.npz")


def default_model_dir() -> Path:
    return Path(__file__).resolve().parents[2] / "models" / "weights" / "generator"


def availability(model_dir: str | Path | None = None) -> str | None:
    """None when the default generator can run; else the reason it cannot (for the user)."""
    d = Path(model_dir) if model_dir else default_model_dir()
    missing = [f for f in REQUIRED_FILES if not (d / f).is_file()]
    if missing:
        return (f"no generator model: {', '.join(str(d / f) for f in missing)} missing "
                "(train and export one: dancingbox train / distill)")
    try:
        inference = importlib.import_module("models.inference")
    except Exception as e:  # noqa: BLE001 - any import failure makes it unavailable
        return f"models.inference cannot be imported: {type(e).__name__}: {e}"
    try:  # the files' contract, checked now rather than by a stage that fails at open
        inference.StreamingGenerator.load(d)
    except inference.ModelFileError as e:
        return f"generator model unusable: {e}"
    return None


def load_factory(path: str):  # noqa: ANN201 - a callable
    module, sep, attr = path.partition(":")
    if not sep:
        raise ValueError(f"generator factory {path!r}: expected 'module:attr'")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


class GeneratorWorker(Worker):
    INPUTS: ClassVar[dict[str, Input]] = {"boxes": Input("all")}
    OUTPUTS: ClassVar[tuple[str, ...]] = ("skeleton",)

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.gen = None
        self.text_encoder = None
        self.max_age_ns = float(params.get("max_age_ms", 250.0)) * 1e6
        # which parts are left and right (from names like arm_l): lets the generator pick
        # the facing a puppet's sides say (models.sides); part_ids index these names
        self.part_sides = None
        if params.get("part_names"):
            from models.sides import sides_of

            self.part_sides = sides_of([str(n) for n in params["part_names"]])
        self._sides_key: bytes | None = None
        self.recent: OrderedDict[tuple[int, int], tuple] = OrderedDict()
        self.steps: dict[str, list[float]] = {"window": [], "window_cpu": []}
        self.stats = {"dropped_stale": 0, "pushed": 0, "published": 0, "windows": 0,
                      "text_refused": 0, "nonfinite_skeletons": 0}

    def open(self, ctx: WorkerContext) -> None:
        super().open(ctx)
        model_dir = self.params.get("model_dir") or default_model_dir()
        self.gen = load_factory(self.params.get("factory", DEFAULT_FACTORY))(model_dir)

    def on_control(self, msg: ControlMessage) -> Iterable[Emit]:
        if isinstance(msg, Reset):
            self.gen.reset()
            self.recent.clear()
        elif isinstance(msg, TextPrompt):
            try:
                embedding = self._embed(msg.text) if msg.text.strip() else None
            except (OSError, ValueError, TypeError) as e:  # refused or no text model
                self.stats["text_refused"] += 1
                self.log(f"text prompt refused ({len(msg.text)} characters): {e}; the previous "
                         "prompt stays")
                return ()
            self.gen.set_text(embedding)
        return ()

    def _embed(self, text: str) -> np.ndarray:
        if self.text_encoder is None:
            from models.text_encoder import TextEncoder

            self.text_encoder = TextEncoder.load()
        cut = self.text_encoder.cut_at(text)
        if cut is not None:
            self.log(f"text prompt is longer than the text model reads: only its first {cut} "
                     f"characters are used ({text[:cut][-40:]!r} is the last part read)")
        return np.asarray(self.text_encoder.encode([text])[0], np.float32)

    def process(self, stream: str, msg: DataMessage) -> Iterable[Emit]:
        if not isinstance(msg, BoxFrame):
            return ()
        # age in this stage's queue: since the stage before published it (its last stamp),
        # not since the glass -- a late frame from a slow track stage is still the newest
        # pose there is (newest-wins sheds that upstream); refusing it left no skeleton at
        # all on a starved machine
        sent = msg.stamps[-1][1] if msg.stamps else msg.capture_ns
        if not self.ctx.offline and time.monotonic_ns() - sent > self.max_age_ns:
            self.stats["dropped_stale"] += 1
            return ()
        self.recent[(msg.frame_id, msg.capture_ns)] = msg.stamps
        while len(self.recent) > 64:
            self.recent.popitem(last=False)
        self.stats["pushed"] += 1
        self._set_sides(msg.part_ids)
        if not self.ctx.offline and hasattr(self.gen, "flush"):
            # answered in tick(), together with any frame that arrived behind it
            return self._emit(self.gen.push(msg.frame_id, msg.capture_ns, msg.corners,
                                            msg.valid, generate=False))
        return self._timed(lambda: self.gen.push(msg.frame_id, msg.capture_ns, msg.corners,
                                                 msg.valid))

    def _set_sides(self, part_ids: np.ndarray) -> None:
        """Tell the generator the sides of this frame's box slots (when they change)."""
        if self.part_sides is None or not hasattr(self.gen, "set_sides"):
            return
        key = np.asarray(part_ids, np.uint8).tobytes()
        if key == self._sides_key:
            return
        self._sides_key = key
        ids = np.asarray(part_ids, np.int64)
        known = ids < len(self.part_sides)
        sides = np.zeros(len(ids), np.int8)
        sides[known] = self.part_sides[ids[known]]
        self.gen.set_sides(sides)

    def tick(self) -> Iterable[Emit]:
        if self.gen is None or not hasattr(self.gen, "flush"):
            return ()
        return self._timed(self.gen.flush)

    def _timed(self, generate: Callable[[], list]) -> list[Emit]:
        """generate() emitted, its wall and CPU time kept per window that published (the
        live stage generates in tick, so the runner's per-message time does not hold it)."""
        t0, c0 = time.perf_counter(), time.process_time()
        outs = generate()
        if outs:
            self.steps["window"].append((time.perf_counter() - t0) * 1e3)
            self.steps["window_cpu"].append((time.process_time() - c0) * 1e3)
        return self._emit(outs)

    def take_steps(self) -> dict[str, list[float]]:
        """Wall and CPU ms of each generated window since the last call (``window``,
        ``window_cpu``)."""
        steps = {k: v for k, v in self.steps.items() if v}
        self.steps = {"window": [], "window_cpu": []}
        return steps

    def _emit(self, outs: list) -> list[Emit]:
        if outs:
            self.stats["windows"] += 1
        out: list[Emit] = []
        for s in outs:
            if not all(np.isfinite(np.asarray(v, np.float64)).all()
                       for v in (s.positions, s.rotations, s.root)):
                self.stats["nonfinite_skeletons"] += 1
                n = self.stats["nonfinite_skeletons"]
                if n <= 5 or n % 100 == 0:
                    self.log(f"frame {s.frame_id}: the generator's skeleton is not finite "
                             f"(NaN/inf): not published (#{n})")
                continue
            stamps = self.recent.get((s.frame_id, s.capture_ns), ())
            out.append(("skeleton", SkeletonFrame(
                frame_id=s.frame_id, capture_ns=s.capture_ns, stamps=stamps,
                positions=np.asarray(s.positions, np.float32),
                rotations=np.asarray(s.rotations, np.float32),
                root_translation=np.asarray(s.root, np.float32),
                foot_contacts=np.asarray(s.contacts, bool))))
        self.stats["published"] += len(out)
        return out

    def counters(self) -> dict[str, int]:
        c = dict(self.stats)
        for name in ("masked_boxes", "dropped_frames"):  # models.inference.StreamingGenerator
            if isinstance(getattr(self.gen, name, None), int):
                c[f"generator_{name}"] = getattr(self.gen, name)
        return c
