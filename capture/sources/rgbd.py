"""RGB-D recordings: a simple on-disk format, a writer and a frame source.

Format (``dancingbox-rgbd/1``), one folder per recording::

    RECORDING/
      intrinsics.json   {"format": "dancingbox-rgbd/1", "fx", "fy", "cx", "cy" (pixels),
                         "width", "height", "dist": [k1, k2, p1, p2, k3] or [],
                         "fps": 30.0, "depth_unit_m": 0.001,
                         "world_from_camera": 4x4 nested list (optional)}
      color/000000.png  colour frame 0: 8-bit BGR as OpenCV writes it (.png or .jpg)
      depth/000000.png  depth frame 0: 16-bit single-channel PNG, depth along the camera Z axis
                        in units of depth_unit_m (default 1 mm: max 65.535 m), 0 = unknown
      frames.csv        optional: "index,capture_ns" per line, the original capture times

Frame files are numbered from 0 with six digits; colour and depth share the number. Depth
is returned as float32 metres with 0 where unknown. Replay modes as for video files:
lossless as fast as possible by default, ``realtime=True`` paced at the recorded fps;
the original capture time is ``meta["recorded_ns"]`` (``capture_ns`` is the replay time).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from capture.sources.base import EndOfStream, FrameSource, Grab, SourceError
from capture.types import CameraIntrinsics, CapturedFrame

FORMAT = "dancingbox-rgbd/1"


class RGBDRecorder:
    """Writes a recording. folder: created if missing (must not hold a recording already);
    intrinsics: of the colour and depth images (registered to each other); fps: nominal;
    color_ext: ".png" (lossless) or ".jpg"; world_from_camera: optional (4, 4) pose."""

    def __init__(self, folder: str | Path, intrinsics: CameraIntrinsics, fps: float = 30.0,
                 color_ext: str = ".png", depth_unit_m: float = 0.001,
                 world_from_camera: np.ndarray | None = None) -> None:
        if color_ext not in (".png", ".jpg"):
            raise ValueError(f"RGBDRecorder: color_ext must be .png or .jpg, got {color_ext!r}")
        self.folder = Path(folder)
        if (self.folder / "intrinsics.json").exists():
            raise FileExistsError(f"{self.folder}: already holds a recording")
        (self.folder / "color").mkdir(parents=True, exist_ok=True)
        (self.folder / "depth").mkdir(exist_ok=True)
        self.intrinsics = intrinsics
        self.color_ext = color_ext
        self.depth_unit_m = depth_unit_m
        self.count = 0
        self._times: list[int] = []
        meta: dict[str, Any] = {"format": FORMAT, "fx": intrinsics.fx, "fy": intrinsics.fy,
                                "cx": intrinsics.cx, "cy": intrinsics.cy,
                                "width": intrinsics.width, "height": intrinsics.height,
                                "dist": list(intrinsics.dist), "fps": fps,
                                "depth_unit_m": depth_unit_m}
        if world_from_camera is not None:
            meta["world_from_camera"] = np.asarray(world_from_camera, dtype=float).tolist()
        (self.folder / "intrinsics.json").write_text(json.dumps(meta, indent=1))

    def write(self, image: np.ndarray, depth: np.ndarray, capture_ns: int = 0) -> None:
        """image: (H, W, 3) uint8 BGR; depth: (H, W) float metres (0/NaN/inf = unknown)."""
        h, w = self.intrinsics.height, self.intrinsics.width
        if image.shape != (h, w, 3) or image.dtype != np.uint8:
            raise ValueError(f"RGBDRecorder: image must be ({h}, {w}, 3) uint8, got "
                             f"{image.shape} {image.dtype}")
        if depth.shape != (h, w):
            raise ValueError(f"RGBDRecorder: depth must be ({h}, {w}), got {depth.shape}")
        d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        d = np.clip(np.round(d / self.depth_unit_m), 0, 65535).astype(np.uint16)
        name = f"{self.count:06d}"
        if not cv2.imwrite(str(self.folder / "color" / f"{name}{self.color_ext}"), image):
            raise OSError(f"{self.folder}: could not write colour frame {name}")
        if not cv2.imwrite(str(self.folder / "depth" / f"{name}.png"), d):
            raise OSError(f"{self.folder}: could not write depth frame {name}")
        self._times.append(int(capture_ns))
        self.count += 1

    def write_frame(self, frame: CapturedFrame) -> None:
        """Write a CapturedFrame that has depth."""
        if frame.depth is None:
            raise ValueError(f"RGBDRecorder: frame {frame.frame_id} has no depth")
        self.write(frame.image, frame.depth, frame.capture_ns)

    def close(self) -> None:
        lines = [f"{i},{t}" for i, t in enumerate(self._times)]
        (self.folder / "frames.csv").write_text("index,capture_ns\n" + "\n".join(lines) + "\n")

    def __enter__(self) -> RGBDRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_intrinsics(folder: Path) -> tuple[CameraIntrinsics, dict[str, Any]]:
    """Intrinsics and the whole header of a recording; SourceError naming what is wrong."""
    path = folder / "intrinsics.json"
    try:
        meta = json.loads(path.read_text())
        intr = CameraIntrinsics(float(meta["fx"]), float(meta["fy"]), float(meta["cx"]),
                                float(meta["cy"]), int(meta["width"]), int(meta["height"]),
                                tuple(float(v) for v in meta.get("dist", [])))
    except FileNotFoundError:
        raise SourceError(f"{folder}: not an RGB-D recording (no intrinsics.json)") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise SourceError(f"{path}: malformed ({type(exc).__name__}: {exc})") from None
    if meta.get("format", FORMAT) != FORMAT:
        raise SourceError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    return intr, meta


class RGBDFolderSource(FrameSource):
    """Replays a recording. folder: the recording; realtime: pace at its fps (else lossless);
    loop: restart at the end; fps: override the recorded frame rate."""

    def __init__(self, folder: str | Path, *, realtime: bool = False, loop: bool = False,
                 fps: float | None = None, **kwargs: Any) -> None:
        super().__init__(f"rgbd {folder}", lossless=not realtime, **kwargs)
        self.folder = Path(folder)
        self.realtime = realtime
        self.loop = loop
        self._fps_override = fps
        self._intr: CameraIntrinsics | None = None
        self._meta: dict[str, Any] = {}
        self._names: list[str] = []
        self._times: dict[int, int] = {}
        self._index = 0

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        return self._intr

    def _open_backend(self) -> None:
        self._intr, self._meta = read_intrinsics(self.folder)
        fps = self._fps_override or float(self._meta.get("fps", 30.0))
        self.pace_fps = fps if self.realtime else None
        colour = {p.stem: p for p in (self.folder / "color").glob("*") if
                  p.suffix.lower() in (".png", ".jpg", ".jpeg")}
        self._names = sorted(colour)
        if not self._names:
            raise SourceError(f"{self.folder}: recording has no colour frames")
        self._colour = colour
        self._times = {}
        csv = self.folder / "frames.csv"
        if csv.exists():
            for line in csv.read_text().splitlines()[1:]:
                if line.strip():
                    i, t = line.split(",")
                    self._times[int(i)] = int(t)
        self._index = 0

    def _read(self) -> Grab:
        if self._index >= len(self._names):
            if not self.loop:
                raise EndOfStream
            self._index = 0
        name = self._names[self._index]
        self._index += 1
        image = cv2.imread(str(self._colour[name]), cv2.IMREAD_COLOR)
        if image is None:
            raise SourceError(f"{self._colour[name]}: not a readable image")
        dpath = self.folder / "depth" / f"{name}.png"
        raw = cv2.imread(str(dpath), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            raise SourceError(f"{dpath}: missing or not a 16-bit single-channel PNG")
        assert self._intr is not None
        if image.shape[:2] != raw.shape or raw.shape != (self._intr.height, self._intr.width):
            raise SourceError(f"{self.folder} frame {name}: colour {image.shape[:2]} / depth "
                              f"{raw.shape} do not match intrinsics "
                              f"{self._intr.height}x{self._intr.width}")
        depth = raw.astype(np.float32) * np.float32(self._meta.get("depth_unit_m", 0.001))
        wfc = self._meta.get("world_from_camera")
        meta: dict[str, object] = {"index": int(name) if name.isdigit() else self._index - 1,
                                   "path": str(self._colour[name])}
        if isinstance(meta["index"], int) and meta["index"] in self._times:
            meta["recorded_ns"] = self._times[meta["index"]]
        return Grab(image=image, depth=depth,
                    world_from_camera=None if wfc is None else np.array(wfc, dtype=np.float64),
                    meta=meta)

    def _close_backend(self) -> None:
        self._names = []
