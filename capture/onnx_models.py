"""Loading user-supplied ONNX vision models (segmenter, point tracker, depth) with clear errors.

Each plug-in declares its contract as ``{name: shape}`` for inputs and outputs, where a shape
entry is an int (must match), a string symbol (``"N"``, ``"H"``: any size, bound per call and
checked on the outputs) or None (any size). :class:`OnnxModel` checks the file exists, parses,
and has the declared inputs and outputs with compatible ranks and fixed sizes, and checks every
output's shape after each run; every failure is a :class:`ModelError` naming the model file and
what was wrong.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import cv2
import numpy as np

Shape = tuple[int | str | None, ...]


class ModelError(RuntimeError):
    """A plug-in model file is missing, invalid or does not follow its documented contract."""


class OnnxModel:
    """An onnxruntime session checked against a declared input/output contract.

    path: the .onnx file; what: plug-in kind for messages ("segmenter"); inputs / outputs:
    ``{name: shape}`` contracts (module docstring); threads: intra-op threads (2 cores here);
    optional_outputs: checked and returned only when the model has them.
    """

    def __init__(self, path: str, what: str, inputs: Mapping[str, Shape],
                 outputs: Mapping[str, Shape], threads: int = 2,
                 optional_outputs: Mapping[str, Shape] | None = None) -> None:
        self.path, self.what = str(path), what
        self.inputs, self.outputs = dict(inputs), dict(outputs)
        if not os.path.isfile(self.path):
            raise ModelError(f"{what} model {self.path!r}: file not found")
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        from models.inference import session_providers

        try:
            providers = session_providers()  # $DANCINGBOX_ORT_PROVIDER: auto, cpu or cuda
        except ValueError as exc:
            raise ModelError(f"{what} model {self.path!r}: {exc}") from None
        try:
            self.session = ort.InferenceSession(self.path, opts, providers=providers)
        except Exception as exc:  # onnxruntime raises several types for bad files
            raise ModelError(
                f"{what} model {self.path!r} is not a valid ONNX model: {exc}") from None
        have_in = {i.name: tuple(i.shape) for i in self.session.get_inputs()}
        have_out = {o.name: tuple(o.shape) for o in self.session.get_outputs()}
        for name, shape in (optional_outputs or {}).items():
            if name in have_out:
                self.outputs[name] = shape
        self.input_shapes = self._check("input", self.inputs, have_in)
        self.output_shapes = self._check("output", self.outputs, have_out)

    def _check(self, kind: str, want: Mapping[str, Shape], have: Mapping[str, tuple]) -> dict:
        for name, shape in want.items():
            if name not in have:
                raise ModelError(
                    f"{self.what} model {self.path!r} lacks {kind} {name!r} {_fmt(shape)}; "
                    f"its {kind}s are {sorted(have)} (see the documented contract)"
                )
            got = have[name]
            if len(got) != len(shape):
                raise ModelError(
                    f"{self.what} model {self.path!r}: {kind} {name!r} has rank {len(got)} "
                    f"{_fmt(got)}, expected rank {len(shape)} {_fmt(shape)}"
                )
            for g, s in zip(got, shape, strict=True):
                if isinstance(s, int) and isinstance(g, int) and g != s:
                    raise ModelError(
                        f"{self.what} model {self.path!r}: {kind} {name!r} has shape {_fmt(got)}, "
                        f"expected {_fmt(shape)}"
                    )
        return {name: have[name] for name in want}

    def fixed_hw(self, name: str) -> tuple[int, int] | None:
        """(H, W) when input ``name`` (…, H, W) has fixed spatial size, else None."""
        shape = self.input_shapes[name]
        h, w = shape[-2], shape[-1]
        return (h, w) if isinstance(h, int) and isinstance(w, int) else None

    def image_tensor(self, image: np.ndarray, name: str) -> tuple[np.ndarray, float, float]:
        """BGR uint8 (H, W, 3) -> ((1, 3, h, w) float32 RGB in [0, 1], sx, sy) where (h, w) is the
        model's fixed input size (or the image's) and s = model pixels per image pixel."""
        h, w = image.shape[:2]
        hw = self.fixed_hw(name)
        img = image if hw is None else cv2.resize(image, (hw[1], hw[0]),
                                                  interpolation=cv2.INTER_AREA)
        t = cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
        t = np.ascontiguousarray(t.transpose(2, 0, 1)[None])  # (H, W, 3) -> (1, 3, H, W)
        return t, img.shape[1] / w, img.shape[0] / h

    def run(self, feeds: Mapping[str, np.ndarray],
            sizes: Mapping[str, int] | None = None) -> dict[str, np.ndarray]:
        """Run and check each declared output against its contract (symbols from ``sizes``)."""
        try:
            values = self.session.run(list(self.outputs), dict(feeds))
        except Exception as exc:
            raise ModelError(f"{self.what} model {self.path!r} failed to run: {exc}") from None
        sizes = dict(sizes or {})
        out = {}
        for (name, shape), v in zip(self.outputs.items(), values, strict=True):
            v = np.asarray(v)
            ok = v.ndim == len(shape) and all(
                s is None or (isinstance(s, int) and d == s) or (isinstance(s, str)
                                                               and sizes.setdefault(s, d) == d)
                for d, s in zip(v.shape, shape, strict=False)
            )
            if not ok:
                raise ModelError(
                    f"{self.what} model {self.path!r}: output {name!r} has shape {v.shape}, "
                    f"expected {_fmt(shape)} with {sizes}"
                )
            out[name] = v
        return out


def _fmt(shape: tuple) -> str:
    return "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"


def add_plugin_arguments(parser, depth: bool = False) -> None:  # noqa: ANN001 - argparse
    """The ONNX plug-in flags shared by the capture commands: --segmenter, --tracker and,
    with ``depth``, --depth-model."""
    parser.add_argument("--segmenter", default=None, metavar="ONNX",
                        help="promptable ONNX segmenter (SAM2-style) instead of the classical one")
    parser.add_argument("--tracker", default=None, metavar="ONNX",
                        help="ONNX point tracker instead of Lucas-Kanade")
    if depth:
        parser.add_argument("--depth-model", default=None, metavar="ONNX",
                            help="ONNX metric depth model (else monocular: ground plane + PnP)")
