"""Torch-free generator inference on onnxruntime: a denoiser session and a streaming sampler.

:class:`OnnxDenoiser` runs an exported generator graph (``distill/export.py``): inputs
``x_t (B,T,139) f32, t (B,) i64, history (B,T,139) f32, hist_mask (B,T) f32, text (B,384) f32,
text_keep (B,) f32, corners (B,T,K,8,3) f32, valid (B,T,K) bool`` -> ``x0 (B,T,139) f32``
(standardised features, :mod:`models.motion_repr`). Opening checks the file against that
contract (names, element types, ranks, fixed sizes): a missing, non-ONNX or wrong-shaped file
is a :class:`ModelFileError` naming the file and the expected vs found shape.

:class:`StreamingGenerator` turns box frames arriving one by one (20 fps) into skeleton frames:
it keeps a sliding window of ``history`` published frames plus ``hop`` new ones, samples the
window with the published frames given as known history (they are never changed), optionally
applies box-joint guidance to the new frames, and publishes the new frames. A box with NaN or
infinite corners counts as missing (``masked_boxes``); a window that comes out non-finite is
not published and restarts the history (``dropped_frames``, logged). Box frames are in
the capture world frame at puppet scale; the generator scales them to human size (see
:func:`puppet_scale`) and places the motion back in the capture world at human scale.
"""

from __future__ import annotations

import json
import logging
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.diffusion import sample_consistency, sample_ddim, sample_from
from models.footlock import FootLock
from models.geometry import matrix_to_quat
from models.guidance import GuidanceConfig, guide_motion
from models.library_player import LibraryPlayer
from models.motion_library import LibraryFileError, MotionLibrary
from models.motion_repr import (
    CONTACT,
    MOTION_DIM,
    Normalizer,
    WindowFrame,
    features_to_motion,
    features_to_positions,
    motion_to_features,
)
from models.sides import has_sides, pick_facing
from models.skeleton import CANONICAL, NUM_JOINTS

log = logging.getLogger(__name__)
WEIGHTS_DIR = Path(__file__).parent / "weights"
#: Height of the union of a human's proxy boxes (toes to head top, with margins), metres.
HUMAN_BOX_HEIGHT_M = 1.80
MAX_BOXES = 8


class ModelFileError(ValueError):
    """A generator model file is missing, unreadable or has the wrong inputs/outputs."""


TEXT_DIM = 384  # models.text_encoder.EMBED_DIM
#: The exported graph's contract (distill/export.py): name -> (element type, shape); a string
#: dimension is any size, an int must match (a dynamic dimension in the file matches anything).
_INPUTS: dict[str, tuple[str, tuple[int | str, ...]]] = {
    "x_t": ("float", ("B", "T", MOTION_DIM)), "t": ("int64", ("B",)),
    "history": ("float", ("B", "T", MOTION_DIM)), "hist_mask": ("float", ("B", "T")),
    "text": ("float", ("B", TEXT_DIM)), "text_keep": ("float", ("B",)),
    "corners": ("float", ("B", "T", "K", 8, 3)), "valid": ("bool", ("B", "T", "K"))}
#: The optional ninth input of models that read the parts' sides (``"sides": true`` in their JSON).
_SIDES_INPUT = {"sides": ("float", ("B", "K"))}
_OUTPUTS: dict[str, tuple[str, tuple[int | str, ...]]] = {
    "x0": ("float", ("B", "T", MOTION_DIM))}


def _fmt(shape: tuple | list) -> str:
    return "(" + ", ".join("?" if d is None else str(d) for d in shape) + ")"


def check_contract(path: Path, kind: str, want: dict[str, tuple[str, tuple]],
                   have: dict[str, tuple[str, tuple]]) -> None:
    """ModelFileError naming the file and the first input/output (``kind``) that differs from
    ``want``: a missing name, another element type, rank or fixed size (expected vs found)."""
    if set(have) != set(want):
        raise ModelFileError(f"generator model {path} has {kind}s {sorted(have)}, expected "
                             f"{sorted(want)} (export it with python -m distill.export)")
    for name, (dtype, shape) in want.items():
        got_type, got = have[name]
        if got_type != f"tensor({dtype})":
            raise ModelFileError(f"generator model {path}: {kind} {name!r} is {got_type}, "
                                 f"expected tensor({dtype})")
        if len(got) != len(shape) or any(isinstance(w, int) and isinstance(g, int) and g != w
                                         for g, w in zip(got, shape, strict=False)):
            raise ModelFileError(f"generator model {path}: {kind} {name!r} has shape "
                                 f"{_fmt(got)}, expected {_fmt(shape)}")


#: Environment variable choosing onnxruntime's execution provider: ``auto`` (default: CUDA
#: when this onnxruntime build has it, else CPU), ``cpu`` or ``cuda``. An environment
#: variable so that it reaches every stage process of the live graph (``bench --provider``).
PROVIDER_ENV = "DANCINGBOX_ORT_PROVIDER"
PROVIDER_CHOICES = ("auto", "cpu", "cuda")


def session_providers(choice: str | None = None) -> list[str]:
    """onnxruntime providers for ``choice`` (default: ``$DANCINGBOX_ORT_PROVIDER`` or auto);
    ValueError naming the problem for an unknown choice or cuda without CUDA."""
    import os

    import onnxruntime as ort

    choice = (choice or os.environ.get(PROVIDER_ENV) or "auto").lower()
    if choice not in PROVIDER_CHOICES:
        raise ValueError(f"execution provider {choice!r}: expected one of {PROVIDER_CHOICES}")
    cuda = "CUDAExecutionProvider" in ort.get_available_providers()
    if choice == "cuda" and not cuda:
        raise ValueError("execution provider cuda: this onnxruntime has no "
                         "CUDAExecutionProvider (install onnxruntime-gpu on a CUDA machine)")
    if choice == "cpu" or not cuda:
        return ["CPUExecutionProvider"]
    return ["CUDAExecutionProvider", "CPUExecutionProvider"]


class OnnxDenoiser:
    """x0 prediction with an exported graph; ``threads`` caps onnxruntime's intra-op threads;
    ``provider``: auto | cpu | cuda (:func:`session_providers`)."""

    def __init__(self, path: str | Path, threads: int = 1, provider: str | None = None) -> None:
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise ModelFileError(f"generator model {path} does not exist")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        try:
            providers = session_providers(provider)
        except ValueError as e:
            raise ModelFileError(f"generator model {path}: {e}") from None
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=providers)
        except Exception as e:  # onnxruntime raises several private types
            raise ModelFileError(f"generator model {path} cannot be loaded (not a valid ONNX "
                                 f"file?): {e}") from None
        have = {i.name: (i.type, tuple(i.shape)) for i in self.session.get_inputs()}
        #: whether the graph reads the parts' sides (:mod:`models.sides`) as a ninth input
        self.takes_sides = "sides" in have
        check_contract(path, "input", {**_INPUTS, **(_SIDES_INPUT if self.takes_sides else {})},
                       have)
        check_contract(path, "output", _OUTPUTS,
                       {o.name: (o.type, tuple(o.shape)) for o in self.session.get_outputs()})

    def __call__(self, x_t: np.ndarray, t: np.ndarray, history: np.ndarray,
                 hist_mask: np.ndarray, text: np.ndarray, text_keep: np.ndarray,
                 corners: np.ndarray, valid: np.ndarray,
                 sides: np.ndarray | None = None) -> np.ndarray:
        """x0 (B, T, 139); ``sides`` (B, K) in {-1, 0, 1} is used by graphs that read it
        (all unknown when None) and ignored by the others."""
        feeds = {"x_t": x_t.astype(np.float32), "t": t.astype(np.int64),
                 "history": history.astype(np.float32), "hist_mask": hist_mask.astype(np.float32),
                 "text": text.astype(np.float32), "text_keep": text_keep.astype(np.float32),
                 "corners": corners.astype(np.float32), "valid": valid.astype(bool)}
        if self.takes_sides:
            feeds["sides"] = slot_sides(sides, len(x_t), corners.shape[2]) if (
                sides is None or np.ndim(sides) == 1) else np.asarray(sides, np.float32)
        return self.session.run(["x0"], feeds)[0]


def takes_sides(den: object) -> bool:
    """Whether a denoiser callable reads the parts' sides as a ninth argument."""
    return bool(getattr(den, "takes_sides", False))


def slot_sides(sides: np.ndarray | None, batch: int, slots: int) -> np.ndarray:
    """(B, K) float32 sides for every window of a batch from (K',) labels (None: unknown)."""
    out = np.zeros((batch, slots), np.float32)
    if sides is not None:
        s = np.asarray(sides, np.float32).reshape(-1)[:slots]
        out[:, : len(s)] = s
    return out


def puppet_scale(corners: np.ndarray, valid: np.ndarray) -> float:
    """Human/puppet scale factor from one box frame: the union of the valid boxes' vertical
    extent maps to :data:`HUMAN_BOX_HEIGHT_M`. corners (K, 8, 3), valid (K,)."""
    c = corners[valid]
    if len(c) == 0:
        raise ValueError("puppet_scale: no valid box")
    extent = float(c[..., 1].max() - min(0.0, float(c[..., 1].min())))
    return HUMAN_BOX_HEIGHT_M / max(extent, 1e-3)


@dataclass
class SkeletonOut:
    """One published frame: positions (22, 3) world m (human scale), rotations (22, 4) local
    quaternions (w, x, y, z), root (3,), contacts (4,) bool, and the box frame it answers."""

    frame_id: int
    capture_ns: int
    positions: np.ndarray
    rotations: np.ndarray
    root: np.ndarray
    contacts: np.ndarray


@dataclass
class StreamingConfig:
    history: int = 8  # published frames given as context (0.4 s). Measured with `dancingbox
    # bench streaming` (6 val clips): seams stay smoother than whole windows at 8 (jerk 1612 vs
    # 2311), while longer context lets the model follow its own past over the boxes (coverage
    # 82 % at 8, 76 % at 12, 68 % at 36)
    hop: int = 1  # new frames per window: 1 -> a window per box frame, no frame held back
    # (each extra frame of hop adds 50 ms of waiting: p50 8 ms at hop 1, 37 ms at 2, 90 at 4)
    steps: int = 4  # sampler steps per window
    sampler: str = "ddim"  # "ddim" (teacher) or "consistency" (distilled student)
    guidance: bool = True
    seed: int = 0
    max_catchup: int = 8  # most frames one window may take when frames queue up (0.4 s)
    context: int = 0  # with history 0: box frames before the new ones given to each window
    # (sampled afresh each time, only the new frames published; the smoothing joins them). The
    # shipped generator.json runs history 0, context 39, smooth 0.8 (session 5): a 40-frame
    # window, the length its teacher was trained on (bench streaming: MPJPE 12.7 cm against
    # 26.9 cm for history 8 + 1 new frame, for 13 ms more per frame)
    foot_lock: bool = False  # pin planted feet (models.footlock), after the smoothing
    library: str = "off"  # a full window without history and a box count the model folder's
    # library.npz serves (models.motion_library): "play" takes the library's motion (matched
    # and played on, LibraryPlayer) as the window's motion, then guidance; "start" noises it
    # to step library_t for one denoiser call; "off" samples from noise. Session 6, dancingbox
    # eval at 6 boxes: 9.5 cm from noise, 4.5 cm start at 250, 3.4 cm play (this denoiser
    # predicts x0 with no skip path: even at step 30 it loses 1.2 cm, 3 cm on a window's
    # last frame)
    library_t: int = 250  # the "start" mode's diffusion step
    guide_smooth: float = 0.0  # weight of the past in the low-pass on guidance's pull
    # (models.inference StreamingGenerator._correction); 0: the pull as guidance gives it
    smooth: float = 0.0  # causal alpha-beta blend of each new frame's features with the
    # constant-velocity prediction from the last two published frames: 0 = off, else the weight
    # of the prediction (0.5: poles at |z| = 0.71, no lag on constant-velocity motion)


_STREAMING = tuple(StreamingConfig.__dataclass_fields__)
LIBRARY_MODES = ("off", "play", "start")
#: After the stream switches between the library's motion and the denoiser's (a box count the
#: library does not serve, the first full window), this many frames are smoothed with at least
#: SWITCH_SMOOTH, so the switch eases in instead of jumping (bench demo-motion)
SWITCH_FRAMES, SWITCH_SMOOTH = 5, 0.9
GUIDE_AFTER = 5  # frames a box must have been valid for before guidance uses it


def load_normalizer(path: Path) -> Normalizer:
    """The feature normaliser of a generator folder; ModelFileError naming the file."""
    if not path.is_file():
        raise ModelFileError(f"generator normaliser {path} does not exist")
    try:
        norm = Normalizer.load(path)
    except Exception as e:  # noqa: BLE001 - numpy raises many types for a bad file
        raise ModelFileError(f"generator normaliser {path} cannot be read (expected an .npz "
                             f"with 'mean' and 'std'): {type(e).__name__}: {e}") from None
    for name in ("mean", "std"):
        v = getattr(norm, name)
        if v.shape != (MOTION_DIM,) or not np.isfinite(v).all():
            raise ModelFileError(f"generator normaliser {path}: {name!r} has shape {v.shape} "
                                 f"or non-finite values, expected ({MOTION_DIM},) finite")
    return norm


def streaming_config(model_dir: str | Path, overrides: dict | None = None) -> StreamingConfig:
    """The runtime settings of a generator folder: its ``generator.json`` ``streaming`` block
    (and ``overrides``) over the :class:`StreamingConfig` defaults; ModelFileError naming the
    file when they do not parse."""
    meta_path = Path(model_dir) / "generator.json"
    try:
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        return StreamingConfig(**{**meta.get("streaming", {}), **(overrides or {})})
    except (ValueError, TypeError, AttributeError) as e:
        raise ModelFileError(f"generator settings {meta_path}: {type(e).__name__}: {e} "
                             f"(expected {{\"streaming\": {{{', '.join(_STREAMING)}}}}})"
                             ) from None


def model_heading(model_dir: str | Path) -> bool:
    """Whether a generator (or training) folder's model works in the heading-turned window
    frame (``"frame": "heading"`` in its ``generator.json`` / ``teacher.json``)."""
    for name in ("generator.json", "teacher.json"):
        path = Path(model_dir) / name
        if path.exists():
            try:
                return json.loads(path.read_text()).get("frame", "anchor") == "heading"
            except (ValueError, AttributeError) as e:
                raise ModelFileError(f"generator settings {path}: {type(e).__name__}: {e}"
                                     ) from None
    return False


class StreamingGenerator:
    """Box frames in (one by one), skeleton frames out; published frames are never changed."""

    def __init__(self, denoiser: OnnxDenoiser, normalizer: Normalizer,
                 cfg: StreamingConfig | None = None, text_embedding: np.ndarray | None = None,
                 scale: float | None = None, heading: bool = False,
                 library: MotionLibrary | None = None) -> None:
        cfg = cfg or StreamingConfig()
        if cfg.library not in LIBRARY_MODES:
            raise ValueError(f"streaming: library {cfg.library!r}, expected one of "
                             f"{LIBRARY_MODES}")
        if cfg.library != "off" and library is None:
            raise ValueError(f"streaming: library {cfg.library!r} needs a motion library")
        self.library = library if cfg.library != "off" else None
        self.player = None
        if self.library is not None:
            self.library.prepare()
            self.player = LibraryPlayer(self.library)
        self.library_windows = 0  # windows that started from a library window
        self._from_library: bool | None = None  # what the last window came from
        self._settle = 0  # frames left to smooth harder after a switch
        self._pull: list[np.ndarray] | None = None  # guidance's pull, filtered (_correction)
        self.heading = heading  # the model's window frame is turned to the boxes' heading
        self.foot_lock = FootLock()
        self.sides: np.ndarray | None = None  # (K,) models.sides of the box slots
        self.den = denoiser
        self.norm = normalizer
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        self.text = np.zeros(384, np.float32) if text_embedding is None else text_embedding
        self.scale = scale
        # world-frame features of the last published frames: the history, and at least the two
        # the smoothing predicts from
        self.published: deque[np.ndarray] = deque(maxlen=max(cfg.history, 2))
        span = max(cfg.history, cfg.context) + max(cfg.hop, cfg.max_catchup)  # frames a
        # window may cover
        self.boxes: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=span)
        self.pending: list[tuple[int, int]] = []  # (frame_id, capture_ns) awaiting output
        # noise per timeline frame, drawn once: a frame sees the same noise in every window it
        # is part of, so successive windows agree and the stream does not flicker
        self.noise: deque[np.ndarray] = deque(maxlen=span)
        self.slots = 0  # the puppet's box count: the most boxes a frame has had
        self.masked_boxes = 0  # boxes pushed as valid with NaN/inf corners (used as missing)
        self.dropped_frames = 0  # frames of windows that came out non-finite (not published)

    @staticmethod
    def load(model_dir: str | Path = WEIGHTS_DIR / "generator", threads: int = 1,
             **kw) -> StreamingGenerator:  # noqa: ANN003
        """From a folder with ``generator.onnx``, ``normalizer.npz`` and ``generator.json``;
        ``threads``: onnxruntime intra-op threads."""
        d = Path(model_dir)
        cfg = streaming_config(d, kw.pop("cfg", {}))
        kw.setdefault("heading", model_heading(d))
        if cfg.library != "off" and "library" not in kw:
            try:
                kw["library"] = MotionLibrary.load(d / "library.npz")
            except LibraryFileError as e:
                raise ModelFileError(f"{e} ({d / 'generator.json'} sets library "
                                     f"{cfg.library!r}; set it to \"off\" to sample from "
                                     f"noise)") from None
        return StreamingGenerator(OnnxDenoiser(d / "generator.onnx", threads=threads),
                                  load_normalizer(d / "normalizer.npz"), cfg, **kw)

    def set_sides(self, sides: np.ndarray | None) -> None:
        """Which box slots are left (+1) and right (-1) parts (0 unknown; :mod:`models.sides`),
        e.g. from the part names; None: unknown."""
        if sides is None:
            self.sides = None
            return
        s = np.zeros(MAX_BOXES, np.int8)
        s[: min(len(sides), MAX_BOXES)] = np.asarray(sides, np.int8)[:MAX_BOXES]
        self.sides = s

    def set_text(self, embedding: np.ndarray | None) -> None:
        self.text = np.zeros(384, np.float32) if embedding is None else embedding

    def reset(self) -> None:
        self.foot_lock.reset()
        self._from_library, self._settle, self._pull = None, 0, None
        if self.player is not None:
            self.player.reset()
        self.published.clear()
        self.boxes.clear()
        self.noise.clear()
        self.pending.clear()
        self.scale = None

    def push(self, frame_id: int, capture_ns: int, corners: np.ndarray,
             valid: np.ndarray, generate: bool = True) -> list[SkeletonOut]:
        """Add one box frame (corners (K, 8, 3) world m at puppet scale, valid (K,)); returns
        the skeleton frames published by this call (``hop`` of them every ``hop`` calls).

        ``generate=False`` only queues the frame (until ``max_catchup`` frames wait): a caller
        that finds several frames waiting queues them all and calls :meth:`flush` once, so a
        backlog costs one window instead of one per frame and latency stays bounded."""
        corners = np.asarray(corners, np.float32)
        valid = np.asarray(valid, bool)
        if corners.ndim != 3 or corners.shape[1:] != (8, 3) or len(corners) > MAX_BOXES:
            raise ValueError(f"corners must be (K<=8, 8, 3), got {corners.shape}")
        if valid.shape != (len(corners),):
            raise ValueError(f"valid must be ({len(corners)},), got {valid.shape}")
        self.slots = max(self.slots, len(corners))
        finite = np.all(np.isfinite(corners), axis=(1, 2))
        self.masked_boxes += int((valid & ~finite).sum())
        valid = valid & finite  # a NaN/inf box is a missing box; its corners are never used
        if self.scale is None and valid.any():
            self.scale = puppet_scale(corners, valid)
        pad_c = np.zeros((MAX_BOXES, 8, 3), np.float32)
        pad_v = np.zeros(MAX_BOXES, bool)
        pad_c[: len(corners)] = np.where(valid[:, None, None], corners, 0.0) * (self.scale or 1.0)
        pad_v[: len(corners)] = valid
        self.boxes.append((pad_c, pad_v))
        self.noise.append(self.rng.standard_normal((self.cfg.steps, MOTION_DIM)).astype(
            np.float32))
        self.pending.append((frame_id, capture_ns))
        wait_for = self.cfg.hop if generate else max(self.cfg.hop, self.cfg.max_catchup)
        if len(self.pending) < wait_for:
            return []
        return self._generate()

    def flush(self) -> list[SkeletonOut]:
        """Publish every queued frame in one window once at least ``hop`` wait; else []."""
        return self._generate() if len(self.pending) >= self.cfg.hop else []

    def _drop_window(self) -> list[SkeletonOut]:
        """A window came out NaN/inf: publish nothing and never feed it back as history (the
        context starts afresh); counted in ``dropped_frames`` and logged."""
        self.dropped_frames += len(self.pending)
        log.warning("generator: a window came out non-finite (NaN/inf); %d frame(s) not "
                    "published, history restarted (%d dropped in all)", len(self.pending),
                    self.dropped_frames)
        self.pending = []
        self.published.clear()
        return []

    def _smooth(self, new: np.ndarray) -> np.ndarray:
        """Causal smoothing of new world-frame features (n, 139): each frame is blended with
        the constant-velocity prediction from the two frames before it (published or just
        smoothed). Contacts are left as generated."""
        prev = list(self.published)[-2:]
        out = new.astype(np.float64).copy()
        for i in range(len(out)):
            b = self.cfg.smooth
            if self._settle > 0:  # just switched between the library and the denoiser
                b, self._settle = max(b, SWITCH_SMOOTH), self._settle - 1
            if len(prev) >= 2:
                pred = 2.0 * prev[-1] - prev[-2]
                out[i, :CONTACT.start] = (b * pred[:CONTACT.start]
                                          + (1 - b) * out[i, :CONTACT.start])
            prev = [*prev[-1:], out[i]]
        return out.astype(np.float32)

    def _correction(self, delta: np.ndarray) -> np.ndarray:
        """Guidance's pull (n, 139) world features, guided less unguided, low-passed over
        time by two cascaded exponential filters of weight ``guide_smooth`` (a critically
        damped second-order filter: a pull that jumps, as a box's noise or a box coming and
        going makes it, eases in without a kink). Contacts are not pulled."""
        a = self.cfg.guide_smooth
        out = np.zeros_like(delta)
        if a <= 0:
            out[:, :CONTACT.start] = delta[:, :CONTACT.start]
            return out
        for i, d in enumerate(delta[:, :CONTACT.start].astype(np.float64)):
            if self._pull is None:
                self._pull = [d, d]
            else:
                self._pull[0] = a * self._pull[0] + (1 - a) * d
                self._pull[1] = a * self._pull[1] + (1 - a) * self._pull[0]
            out[i, :CONTACT.start] = self._pull[1]
        return out

    def _generate(self) -> list[SkeletonOut]:
        hop = len(self.pending)
        hist = np.array(list(self.published)[-self.cfg.history:]) if (
            self.cfg.history and self.published) else np.zeros((0, MOTION_DIM))
        h = len(hist)
        # history is a prefix of the window (as in training); without history, ``context``
        # past box frames come first, sampled freely
        n0 = h + (0 if h else min(self.cfg.context, len(self.boxes) - hop))  # first new frame
        t = n0 + hop
        boxes = list(self.boxes)[-t:]
        corners = np.stack([b[0] for b in boxes])  # (T, 8, 8, 3)
        valid = np.stack([b[1] for b in boxes])  # (T, 8)
        # the window frame is anchored (and, for heading models, turned) at the boxes, as in
        # training, never at the generated root: a root that followed its own past would drift
        wf = WindowFrame.from_boxes(corners, valid, self.heading,
                                    hist[-1, [0, 2]] if h else None)
        # a full window without history may start from the nearest library window, which
        # fixes the facing too; else both facings (one batch of two) when named left/right
        # parts can tell them apart and no history fixes the facing already (models.sides)
        # (a puppet whose box count has no index of its own may be matched into a bigger one's:
        # models.motion_library.INJECT)
        slots = (self.library.serving(self.slots) or self.slots) if (
            self.player is not None and self.slots) else None
        start = self.player.start(corners, valid, wf, slots, hop) if (
            self.player is not None and not h) else None
        frames = [wf, wf.flipped()] if (start is None and self.heading and not h and has_sides(
            self.sides, valid)) else [wf]
        b = len(frames)
        history = np.zeros((b, t, MOTION_DIM), np.float32)
        history[:, :h] = self.norm.normalize(wf.features_to_window(hist)) if h else 0.0
        hist_mask = np.zeros((b, t), np.float32)
        hist_mask[:, :h] = 1.0
        c_local = np.stack([f.corners_to_window(corners, valid) for f in frames])
        v = np.repeat(valid[None], b, axis=0)
        text = np.repeat(self.text[None].astype(np.float32), b, axis=0)
        keep = np.full(b, float(np.linalg.norm(self.text) > 0), np.float32)

        extra = (slot_sides(self.sides, b, c_local.shape[2]),) if takes_sides(self.den) else ()

        def denoise(x_t: np.ndarray, tt: np.ndarray) -> np.ndarray:
            x0 = self.den(x_t, tt, history, hist_mask, text, keep, c_local, v, *extra)
            x0[:, :h] = history[:, :h]  # published frames are known exactly
            return x0

        noises = np.stack(list(self.noise)[-t:], axis=1)[:, None]  # (steps, 1, T, D)
        noises = np.repeat(noises, b, axis=1)  # the same noise for both facings
        if self.player is not None and (start is not None) != self._from_library:
            if self._from_library is not None:
                self._settle = SWITCH_FRAMES
            self._from_library = start is not None
        if start is not None:
            self.library_windows += 1
            z = self.norm.normalize(start)[None] if self.cfg.library == "play" else sample_from(
                denoise, self.norm.normalize(start)[None], self.cfg.library_t, noises[0])
        elif self.cfg.sampler == "consistency":
            z = sample_consistency(denoise, (b, t, MOTION_DIM), self.cfg.steps, self.rng,
                                   noises=noises)
        else:
            z = sample_ddim(denoise, (b, t, MOTION_DIM), self.cfg.steps, self.rng,
                            x_init=noises[0])
        pick = 0
        if b == 2:
            pos2 = features_to_positions(self.norm.denormalize(z))  # (2, T, 22, 3)
            pick = pick_facing(pos2, c_local, valid, self.sides)
        wf, c_local, v = frames[pick], c_local[pick:pick + 1], v[:1]
        feats = self.norm.denormalize(z[pick])  # (T, 139) window frame
        if not np.isfinite(feats).all():  # before guidance: its SVDs do not take NaN
            return self._drop_window()
        root, rot, contacts = features_to_motion(feats)
        # a box guides once it has been valid for GUIDE_AFTER frames: one that flickers in and
        # out (a part the tracker keeps losing) would pull the joints to it and let go
        held = v[0, max(0, t - GUIDE_AFTER):].all(axis=0)  # (K,)
        g_valid = v[0, n0:] & held[None]
        new = wf.features_to_world(motion_to_features(root[n0:], rot[n0:], contacts[n0:]))
        if self.cfg.guidance and g_valid.any():  # FK is per frame: guide the new ones only
            root[n0:], rot[n0:] = guide_motion(root[n0:], rot[n0:], c_local[0, n0:],
                                               g_valid, GuidanceConfig())
            guided = wf.features_to_world(motion_to_features(root[n0:], rot[n0:],
                                                             contacts[n0:]))
            new = new + self._correction(guided - new)
        elif self.cfg.guide_smooth > 0:
            new = new + self._correction(np.zeros_like(new))  # the last pull lets go smoothly
        if self.cfg.smooth > 0:  # in the world frame, where published frames live
            new = self._smooth(new)
        root_w, rot_w, planted = features_to_motion(new)  # (n, 3), (n, 22, 3, 3) world
        if self.cfg.foot_lock:  # an output filter: the published features stay as generated
            rot_w = np.stack([self.foot_lock.step(r, q, c)
                              for r, q, c in zip(root_w, rot_w, planted, strict=True)])
        pos = CANONICAL.fk(rot_w, root_w)[0]
        quats = matrix_to_quat(rot_w)
        if not (np.isfinite(new).all() and np.isfinite(pos).all() and np.isfinite(quats).all()):
            return self._drop_window()
        out = []
        for i, (fid, ns) in enumerate(self.pending):
            self.published.append(new[i])
            out.append(SkeletonOut(fid, ns, pos[i].astype(np.float32),
                                   quats[i].astype(np.float32),
                                   root_w[i].astype(np.float32),
                                   new[i, CONTACT] > 0.5))
        self.pending = []
        assert quats.shape[1] == NUM_JOINTS
        return out
