"""Tiny ONNX models the tests export themselves with onnx.helper (no torch, no downloads)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = [helper.make_opsetid("", 17)]


def _const(name: str, value: np.ndarray) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(
        np.asarray(value, np.float32), name))


def _ints(name: str, value: list[int]) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(
        np.array(value, np.int64), name))


def segmenter(path: Path, size: int = 64, radius_px: float = 14.0) -> Path:
    """A promptable segmenter following OnnxSegmenter's contract.

    masks[k] logit = min(brightness - 0.5, (radius^2 - d^2) / radius^2) where d is the distance
    of the pixel from the mean of prompt k's positive points: bright pixels near the prompt.
    image (1, 3, S, S), point_coords (K, P, 2), point_labels (K, P) -> masks (K, 1, S, S),
    iou_predictions (K, 1).
    """
    gy, gx = np.mgrid[0:size, 0:size].astype(np.float32)
    nodes = [
        _const("gx", gx[None, None]), _const("gy", gy[None, None]),
        _const("half", np.array(0.5)), _const("r2", np.array(radius_px ** 2)),
        _const("eps", np.array(1e-6)),
        _ints("ax1", [1]), _ints("neg1", [-1]), _ints("ax23", [2, 3]),
        helper.make_node("ReduceMean", ["image"], ["gray"], axes=[1], keepdims=1),  # (1,1,S,S)
        helper.make_node("Sub", ["gray", "half"], ["bright"]),
        helper.make_node("Relu", ["point_labels"], ["w"]),  # (K, P): 1 for positives
        helper.make_node("Unsqueeze", ["w", "neg1"], ["w3"]),  # (K, P, 1)
        helper.make_node("Mul", ["point_coords", "w3"], ["wc"]),
        helper.make_node("ReduceSum", ["wc", "ax1"], ["sc"], keepdims=0),  # (K, 2)
        helper.make_node("ReduceSum", ["w", "ax1"], ["sw"], keepdims=1),  # (K, 1)
        helper.make_node("Add", ["sw", "eps"], ["swe"]),
        helper.make_node("Div", ["sc", "swe"], ["mean"]),  # (K, 2)
        helper.make_node("Split", ["mean"], ["mx", "my"], axis=1),  # (K, 1) each
        helper.make_node("Unsqueeze", ["mx", "ax23"], ["mx4"]),  # (K, 1, 1, 1)
        helper.make_node("Unsqueeze", ["my", "ax23"], ["my4"]),
        helper.make_node("Sub", ["gx", "mx4"], ["dx"]),  # (K, 1, S, S)
        helper.make_node("Sub", ["gy", "my4"], ["dy"]),
        helper.make_node("Mul", ["dx", "dx"], ["dx2"]),
        helper.make_node("Mul", ["dy", "dy"], ["dy2"]),
        helper.make_node("Add", ["dx2", "dy2"], ["d2"]),
        helper.make_node("Sub", ["r2", "d2"], ["near_px"]),
        helper.make_node("Div", ["near_px", "r2"], ["near"]),
        helper.make_node("Min", ["bright", "near"], ["masks"]),  # broadcast -> (K, 1, S, S)
        helper.make_node("ReduceMean", ["masks"], ["iou_predictions"], axes=[2, 3], keepdims=0),
    ]
    graph = helper.make_graph(
        nodes, "tiny_segmenter",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, size, size]),
         helper.make_tensor_value_info("point_coords", TensorProto.FLOAT, ["K", "P", 2]),
         helper.make_tensor_value_info("point_labels", TensorProto.FLOAT, ["K", "P"])],
        [helper.make_tensor_value_info("masks", TensorProto.FLOAT, ["K", 1, size, size]),
         helper.make_tensor_value_info("iou_predictions", TensorProto.FLOAT, ["K", 1])],
    )
    return _save(graph, path)


def tracker(path: Path, size: int = 32, shift: tuple[float, float] = (1.5, -2.0)) -> Path:
    """A pair tracker following OnnxPointTracker's contract that moves every point by a fixed
    shift (model pixels) and calls it visible: tests the wiring and coordinate scaling."""
    nodes = [
        _const("shift", np.array(shift)[None, None]),  # (1, 1, 2)
        _const("zero", np.array(0.0)), _const("one", np.array(1.0)),
        helper.make_node("Add", ["points0", "shift"], ["points1"]),
        helper.make_node("ReduceMax", ["points0"], ["pmax"], axes=[2], keepdims=0),  # (1, N)
        helper.make_node("Mul", ["pmax", "zero"], ["z"]),
        helper.make_node("Add", ["z", "one"], ["visibility"]),
    ]
    graph = helper.make_graph(
        nodes, "tiny_tracker",
        [helper.make_tensor_value_info("image0", TensorProto.FLOAT, [1, 3, size, size]),
         helper.make_tensor_value_info("image1", TensorProto.FLOAT, [1, 3, size, size]),
         helper.make_tensor_value_info("points0", TensorProto.FLOAT, [1, "N", 2])],
        [helper.make_tensor_value_info("points1", TensorProto.FLOAT, [1, "N", 2]),
         helper.make_tensor_value_info("visibility", TensorProto.FLOAT, [1, "N"])],
    )
    return _save(graph, path)


def depth(path: Path, size: int = 16, metres: float = 0.8) -> Path:
    """A depth model following OnnxDepth's contract: depth = metres + 0 * image (constant)."""
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["g"], axes=[1], keepdims=1),  # (1,1,S,S)
        _const("zero", np.array(0.0)), _const("m", np.array(metres)),
        helper.make_node("Mul", ["g", "zero"], ["z"]),
        helper.make_node("Add", ["z", "m"], ["depth"]),
    ]
    graph = helper.make_graph(
        nodes, "tiny_depth",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, 1, size, size])],
    )
    return _save(graph, path)


def renamed_segmenter(path: Path) -> Path:
    """Valid ONNX, wrong contract: its inputs are called 'img' and 'pts'."""
    nodes = [helper.make_node("Identity", ["img"], ["masks"])]
    graph = helper.make_graph(
        nodes, "wrong_names",
        [helper.make_tensor_value_info("img", TensorProto.FLOAT, [1, 1, 8, 8]),
         helper.make_tensor_value_info("pts", TensorProto.FLOAT, [1, 1, 2])],
        [helper.make_tensor_value_info("masks", TensorProto.FLOAT, [1, 1, 8, 8])],
    )
    return _save(graph, path)


def rank3_segmenter(path: Path, size: int = 16) -> Path:
    """Right names, wrong shape: 'masks' is (K, S, S) instead of (K, M, h, w)."""
    nodes = [
        _const("zero", np.array(0.0)),
        helper.make_node("Mul", ["point_labels", "zero"], ["pl0"]),  # (K, P)
        helper.make_node("ReduceMean", ["image"], ["g"], axes=[1], keepdims=0),  # (1, S, S)
        helper.make_node("ReduceSum", ["pl0", "ax1"], ["k1"], keepdims=1),  # (K, 1)
        _ints("ax1", [1]),
        helper.make_node("Unsqueeze", ["k1", "ax2"], ["k3"]),  # (K, 1, 1)
        _ints("ax2", [2]),
        helper.make_node("Add", ["g", "k3"], ["masks"]),  # (K, S, S)
    ]
    graph = helper.make_graph(
        nodes, "rank3",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, size, size]),
         helper.make_tensor_value_info("point_coords", TensorProto.FLOAT, ["K", "P", 2]),
         helper.make_tensor_value_info("point_labels", TensorProto.FLOAT, ["K", "P"])],
        [helper.make_tensor_value_info("masks", TensorProto.FLOAT, ["K", size, size])],
    )
    return _save(graph, path)


def _toposort(nodes: list[onnx.NodeProto], inputs: set[str]) -> list[onnx.NodeProto]:
    """Order nodes so every input is produced before it is used."""
    produced = set(inputs)
    out, rest = [], list(nodes)
    while rest:
        for n in rest:
            if all(i in produced for i in n.input):
                out.append(n)
                produced.update(n.output)
                rest.remove(n)
                break
        else:
            raise ValueError("cycle or missing input in test graph")
    return out


def _save(graph: onnx.GraphProto, path: Path) -> Path:
    names = {i.name for i in graph.input}
    graph = helper.make_graph(_toposort(list(graph.node), names), graph.name, graph.input,
                              graph.output)
    model = helper.make_model(graph, opset_imports=OPSET)
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path
