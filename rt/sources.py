"""Frame sources by name for the runtime, and camera parameters as plain (JSON) data.

``build_source(params)`` makes a :class:`capture.sources.base.FrameSource` from a params map
(what ``dancingbox live --source ...`` and the capture stage's ``[stages.capture.params]``
hold). Keys: ``source`` = ``synthetic`` | ``webcam`` | ``file`` (a video file or an image
folder) | ``rgbd`` (a dancingbox-rgbd/1 folder) | ``webrtc``; ``path`` (file/rgbd),
``device`` (webcam index or URL), ``width``/``height``/``fps`` (webcam request; synthetic
size and rate), ``loop`` (file), ``preset``/``occluder``/``noise``/``seed``/``frames``
(synthetic). ``realtime``: pace files and the synthetic scene at their frame rate with
read-latest semantics (live) instead of lossless as-fast-as-possible (offline).
``probe`` (default): open and close a video file once, so that a corrupt, truncated or
unsupported file fails here (SourceConfigError naming the file and the reason) before a graph
starts; cameras are not probed (they may be plugged in later: the capture stage retries).

Camera maps: ``{"fx", "fy", "cx", "cy", "width", "height", "dist": [...],
"world_from_camera": 4x4 nested list or null}`` (pixels; world metres, +Y up).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

SOURCES = ("synthetic", "webcam", "file", "rgbd", "webrtc")


class SourceConfigError(ValueError):
    """Bad source parameters; the message names the parameter."""


def synthetic_scene(params: dict[str, Any]):  # noqa: ANN201 - capture type, imported lazily
    from capture.sources.synthetic import SyntheticScene

    return SyntheticScene(str(params.get("preset", "humanoid6")),
                          width=int(params.get("width", 640)),
                          height=int(params.get("height", 480)),
                          fps=float(params.get("fps", 30.0)),
                          occluder=bool(params.get("occluder", False)),
                          noise_std=float(params.get("noise", 0.0)),
                          seed=int(params.get("seed", 0)))


def build_source(params: dict[str, Any], realtime: bool = True,  # noqa: ANN201
                 probe: bool = True):
    """A FrameSource for ``params`` (module docstring); SourceConfigError when unusable."""
    kind = params.get("source", "synthetic")
    if kind == "synthetic":
        from capture.sources.synthetic import SyntheticSource

        frames = params.get("frames")
        return SyntheticSource(synthetic_scene(params), realtime=realtime,
                               n_frames=int(frames) if frames else None)
    if kind == "webcam":
        from capture.sources.webcam import OpenCVCameraSource

        dev = params.get("device", 0)
        dev = int(dev) if isinstance(dev, str) and dev.isdigit() else dev
        return OpenCVCameraSource(dev, width=params.get("width"), height=params.get("height"),
                                  fps=params.get("fps"))
    if kind in ("file", "rgbd"):
        path = params.get("path")
        if not path:
            raise SourceConfigError(f"source {kind}: give the path (--path FILE)")
        p = Path(path)
        if not p.exists():
            raise SourceConfigError(f"source {kind}: {p} does not exist")
        loop = bool(params.get("loop", False))
        if kind == "rgbd":
            from capture.sources.rgbd import RGBDFolderSource

            return RGBDFolderSource(p, realtime=realtime, loop=loop)
        if p.is_dir():
            from capture.sources.image_folder import ImageFolderSource

            return ImageFolderSource(p, fps=float(params.get("fps", 30.0)), realtime=realtime,
                                     loop=loop)
        from capture.sources.base import SourceError
        from capture.sources.video_file import VideoFileSource

        source = VideoFileSource(p, realtime=realtime, loop=loop)
        if probe:
            try:
                source.probe()
            except SourceError as e:
                raise SourceConfigError(f"source file: {e}") from None
        return source
    if kind == "webrtc":
        raise SourceConfigError(
            "source webrtc: a WebRTC track comes from the browser page's peer connection; "
            "start it from the web preview (its signalling server hands the track to "
            "capture.sources.webrtc.WebRTCTrackSource). The CLI cannot open one by itself")
    raise SourceConfigError(f"unknown source {kind!r}; expected one of {', '.join(SOURCES)}")


def camera_to_dict(intrinsics, world_from_camera: np.ndarray | None) -> dict[str, Any]:  # noqa: ANN001
    i = intrinsics
    return {"fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy, "width": i.width,
            "height": i.height, "dist": list(i.dist),
            "world_from_camera": None if world_from_camera is None
            else np.asarray(world_from_camera, float).tolist()}


def camera_from_dict(d: dict[str, Any] | None):  # noqa: ANN201 - (CameraIntrinsics, (4,4))
    """-> (CameraIntrinsics | None, world_from_camera (4, 4) | None)."""
    if not d:
        return None, None
    from capture.types import CameraIntrinsics

    try:
        intr = CameraIntrinsics(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                                int(d["width"]), int(d["height"]),
                                tuple(float(v) for v in d.get("dist", [])))
        wfc = d.get("world_from_camera")
        wfc = None if wfc is None else np.asarray(wfc, dtype=np.float64).reshape(4, 4)
    except (KeyError, TypeError, ValueError) as e:
        raise SourceConfigError(f"camera parameters: {type(e).__name__}: {e}") from None
    return intr, wfc


def intrinsics_camera(path: str | None, camera: dict[str, Any] | None
                      ) -> dict[str, Any] | None:
    """``--intrinsics FILE`` (live, process): the file's camera (intrinsics, and its ground
    when it has one) in place of ``camera``; without a file and without a known camera, print
    the default field of view that the pipeline will assume. SourceConfigError for a file
    that cannot be used."""
    from capture.calibration import CalibrationError, default_fov_note, read_camera_file

    if path:
        try:
            intr, wfc = read_camera_file(path)
        except CalibrationError as e:
            raise SourceConfigError(str(e)) from None
        return camera_to_dict(intr, wfc)
    if camera is None:
        print(default_fov_note(), file=sys.stderr)
    return camera


def known_camera(params: dict[str, Any]) -> dict[str, Any] | None:
    """The camera of a source when it is known without opening a device (synthetic scene:
    exact; RGB-D folder: its intrinsics.json); None otherwise (the pipeline then assumes)."""
    kind = params.get("source", "synthetic")
    if kind == "synthetic":
        scene = synthetic_scene(params)
        return camera_to_dict(scene.intrinsics, scene.world_from_camera)
    if kind == "rgbd" and params.get("path"):
        from capture.sources.rgbd import read_intrinsics

        intr, meta = read_intrinsics(Path(params["path"]))
        return camera_to_dict(intr, meta.get("world_from_camera"))
    return None
