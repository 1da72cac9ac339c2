"""Export a trained generator to ONNX for the torch-free runtime (:mod:`models.inference`).

``python -m distill.export --model runs/teacher --out models/weights/generator`` writes
``generator.onnx`` (box encoder + prior + ControlNet branch, one x0 prediction per call, dynamic
batch, frames and box slots), ``normalizer.npz`` and ``generator.json`` (config, streaming
defaults, provenance). ``export_model`` is also used by tests on small random models.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import torch

from models.denoiser import build_model

INPUT_NAMES = ["x_t", "t", "history", "hist_mask", "text", "text_keep", "corners", "valid"]


class _Wrapper(torch.nn.Module):
    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, x_t, t, history, hist_mask, text, text_keep, corners, valid, *sides):  # noqa: ANN001, ANN002, ANN201
        return self.model(x_t, t, history, hist_mask, text, text_keep, corners, valid, *sides)


def reads_sides(model: torch.nn.Module) -> bool:
    """Whether ``model`` takes the parts' sides (B, K) as a ninth input (:mod:`models.sides`)."""
    return bool(getattr(model, "sides", False))


def example_inputs(b: int = 1, t: int = 12, k: int = 8, d: int = 139,
                   sides: bool = False) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(0)
    out = (torch.randn(b, t, d, generator=g), torch.full((b,), 500, dtype=torch.long),
           torch.randn(b, t, d, generator=g), torch.ones(b, t), torch.randn(b, 384, generator=g),
           torch.ones(b), torch.randn(b, t, k, 8, 3, generator=g),
           torch.ones(b, t, k, dtype=torch.bool))
    return out + ((torch.randint(-1, 2, (b, k), generator=g).float(),) if sides else ())


def export_model(model: torch.nn.Module, path: str | Path) -> None:
    """Write ``model`` as an ONNX graph with dynamic batch, frame and box axes."""
    model = model.eval()
    dyn = {"x_t": {0: "B", 1: "T"}, "t": {0: "B"}, "history": {0: "B", 1: "T"},
           "hist_mask": {0: "B", 1: "T"}, "text": {0: "B"}, "text_keep": {0: "B"},
           "corners": {0: "B", 1: "T", 2: "K"}, "valid": {0: "B", 1: "T", 2: "K"},
           "x0": {0: "B", 1: "T"}}
    sides = reads_sides(model)
    names = INPUT_NAMES + (["sides"] if sides else [])
    if sides:
        dyn["sides"] = {0: "B", 1: "K"}
    with torch.no_grad():
        torch.onnx.export(_Wrapper(model).eval(), example_inputs(sides=sides), str(path),
                          input_names=names,
                          output_names=["x0"], dynamic_axes=dyn, opset_version=17,
                          dynamo=False)


def load_teacher(model_dir: str | Path) -> torch.nn.Module:
    """The trained model of a run folder (``teacher.json`` says which architecture)."""
    d = Path(model_dir)
    cfg = json.loads((d / "teacher.json").read_text())
    model = build_model(cfg)
    if (d / "teacher.pt").exists():
        state = torch.load(d / "teacher.pt", map_location="cpu", weights_only=True)
    elif (d / "ckpt_direct.pt").exists():  # a run still training: its latest checkpoint
        from distill.trainer import load_weights

        ck = load_weights(d / "ckpt_direct.pt")
        state = ck.get("ema", ck["model"])  # the weight average, as teacher.pt will hold
    else:
        raise FileNotFoundError(f"{d}: no teacher.pt (or ckpt_direct.pt of a running run)")
    model.load_state_dict(state)
    return model.eval()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--model", required=True, help="training folder with teacher.pt/.json")
    p.add_argument("--out", required=True, help="folder to write generator.onnx and friends")
    p.add_argument("--steps", type=int, default=8, help="default sampler steps at run time")
    p.add_argument("--sampler", choices=["ddim", "consistency"], default="ddim",
                   help="sampler the runtime uses with this model")
    p.add_argument("--history", type=int, default=0,
                   help="runtime: published frames given to each window as known history")
    p.add_argument("--context", type=int, default=39,
                   help="runtime, with --history 0: past box frames in each window (39: a "
                        "40-frame window, the length the direct model trains on)")
    p.add_argument("--smooth", type=float, default=0.7,
                   help="runtime: weight of the constant-velocity prediction in the causal "
                        "blend of each new frame (0: off)")
    p.add_argument("--no-guidance", action="store_true",
                   help="runtime: no box-joint guidance of the new frames")
    p.add_argument("--foot-lock", action="store_true",
                   help="runtime: pin planted feet (models.footlock)")
    p.add_argument("--library", default=None, metavar="NPZ",
                   help="motion library to ship beside the graph as library.npz (write it "
                        "with python -m distill.library_build); an existing one in --out stays")
    p.add_argument("--library-mode", choices=["off", "play", "start"], default=None,
                   help="runtime: play a window's nearest library window, start the denoiser "
                        "from it, or off (default: play when a library is shipped, else off)")
    p.add_argument("--library-t", type=int, default=250, metavar="STEP",
                   help="runtime, --library-mode start: the step the library window is "
                        "noised to before the one denoiser call")
    p.add_argument("--note", default="", help="a line on how the settings were chosen")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.library:
        shutil.copy(a.library, out / "library.npz")
    has_library = (out / "library.npz").exists()
    mode = a.library_mode or ("play" if has_library else "off")
    if mode != "off" and not has_library:
        p.error(f"--library-mode {mode} needs a motion library: pass --library NPZ")
    model = load_teacher(a.model)
    export_model(model, out / "generator.onnx")
    shutil.copy(Path(a.model) / "normalizer.npz", out / "normalizer.npz")
    streaming = {"steps": a.steps, "sampler": a.sampler, "history": a.history,
                 "context": 0 if a.history else a.context, "hop": 1, "smooth": a.smooth,
                 "guidance": not a.no_guidance, "foot_lock": a.foot_lock,
                 "library": mode, "library_t": a.library_t}
    trained = json.loads((Path(a.model) / "teacher.json").read_text()).get("trained")
    meta = {**model.config_dict(), "streaming": streaming, "source": str(a.model),
            **({"trained": trained} if trained else {}),
            **({"streaming_note": a.note} if a.note else {})}
    (out / "generator.json").write_text(json.dumps(meta, indent=2))
    size_mb = (out / "generator.onnx").stat().st_size / 1e6
    print(f"wrote {out / 'generator.onnx'} ({size_mb:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
