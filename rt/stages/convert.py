"""Conversions between capture's in-process types and wire messages.

Depth: capture uses float32 metres along camera Z (0 or NaN = unknown); the wire
(:class:`rt.messages.VideoFrame`) carries uint16 millimetres (0 = unknown, max 65.535 m).
"""

from __future__ import annotations

import numpy as np

from rt.messages import MAX_BOXES, BoxFrame, PartMasks, PointTracks, VideoFrame


def depth_m_to_mm(depth: np.ndarray) -> np.ndarray:
    """(H, W) float metres -> (H, W) uint16 mm; NaN, inf, <= 0 and > 65.535 m become 0.

    One scaled copy, rounded in place (the capture stage does this to every camera frame:
    1280x720 in 1.1 ms, where converting NaN first and rounding into new arrays took 2.5)."""
    d = np.multiply(depth, np.float32(1000.0), dtype=np.float32)
    with np.errstate(invalid="ignore"):
        ok = (d > 0) & (d <= 65535)  # False for NaN
    np.rint(d, out=d)
    d[~ok] = 0
    return d.astype(np.uint16)


def depth_mm_to_m(depth: np.ndarray) -> np.ndarray:
    """(H, W) uint16 mm -> (H, W) float32 metres, 0 -> NaN (unknown)."""
    d = depth.astype(np.float32) / 1000.0
    d[depth == 0] = np.nan
    return d


def frame_to_message(frame, depth: bool = True) -> VideoFrame:  # noqa: ANN001 - CapturedFrame
    """CapturedFrame -> VideoFrame (bgr8; depth in mm when present and wanted)."""
    img = np.ascontiguousarray(frame.image)
    h, w = img.shape[:2]
    d = depth_m_to_mm(frame.depth) if depth and frame.depth is not None else None
    return VideoFrame(frame_id=frame.frame_id, capture_ns=frame.capture_ns, width=w, height=h,
                      pixel_format="bgr8", pixels=img, depth=d)


def message_to_frame(msg: VideoFrame, intrinsics=None, world_from_camera=None):  # noqa: ANN001, ANN201
    """VideoFrame -> CapturedFrame (BGR; depth back in metres)."""
    from capture.types import CapturedFrame

    img = msg.pixels
    if msg.pixel_format == "rgb8":
        img = np.ascontiguousarray(img[..., ::-1])
    elif msg.pixel_format == "gray8":
        img = np.repeat(img, 3, axis=2)
    depth = None if msg.depth is None else depth_mm_to_m(msg.depth)
    return CapturedFrame(msg.frame_id, msg.capture_ns, img, depth, intrinsics,
                         world_from_camera)


def estimate_to_boxes(est, stamps: tuple = (),  # noqa: ANN001 - BoxEstimate
                      part_ids: np.ndarray | None = None) -> BoxFrame:
    """The sliding window's BoxEstimate -> BoxFrame (K <= 8). part_ids: (K,) the UI's part
    index of each pipeline part (default 0..K-1). A part whose corners or confidence are not
    finite in float32 (a failed fit: NaN, inf, or beyond float32's range) is sent as missing:
    ``valid`` False, corners 0, confidence 0 (see :func:`nonfinite_parts`)."""
    k = min(len(est.corners), MAX_BOXES)
    ids = np.arange(k) if part_ids is None else np.asarray(part_ids)[:k]
    with np.errstate(over="ignore", invalid="ignore"):  # out of float32 range -> inf: caught
        corners = np.asarray(est.corners[:k], np.float32)  # (k, 8, 3)
        conf = np.asarray(est.confidence[:k], np.float32)  # (k,)
    bad = nonfinite_parts(corners, conf)
    return BoxFrame(frame_id=est.frame_id, capture_ns=est.capture_ns, stamps=stamps,
                    corners=np.where(bad[:, None, None], np.float32(0), corners),
                    part_ids=ids.astype(np.uint8),
                    valid=np.asarray(est.valid[:k], bool) & ~bad,
                    confidence=np.clip(np.where(bad, np.float32(0), conf), 0, 1))


def nonfinite_parts(corners: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """(K,) bool: parts whose corners (K, 8, 3) or confidence (K,) are not all finite."""
    return ~(np.isfinite(corners).all(axis=(1, 2)) & np.isfinite(confidence))


def tracks_to_message(tracks, frame_id: int, capture_ns: int, stamps: tuple = (),  # noqa: ANN001
                      max_tracks: int = 4096) -> PointTracks:
    n = min(len(tracks.points), max_tracks)
    pts = np.nan_to_num(np.asarray(tracks.points[:n], np.float32))
    return PointTracks(frame_id=frame_id, capture_ns=capture_ns, stamps=stamps, points=pts,
                       part_ids=np.clip(tracks.part_ids[:n], 0, MAX_BOXES - 1).astype(np.uint8),
                       visible=np.asarray(tracks.visible[:n], bool))


#: Label values as they are, those above MAX_BOXES clamped to it (a part's label is k + 1).
_CLAMP = np.minimum(np.arange(256), MAX_BOXES).astype(np.uint8)


def labels_to_message(labels: np.ndarray, frame_id: int, capture_ns: int,
                      stamps: tuple = (), lut: np.ndarray | None = None) -> PartMasks:
    """PartMasks from a label image (values above :data:`MAX_BOXES` clamped to it);
    ``lut``: (256,) uint8 applied to the labels first (e.g. the pipeline's part order to the
    UI's). A uint8 image takes one table look-up (OpenCV's, about 0.1 ms at 640x480, against
    1.4 ms for numpy's fancy index and clamp; the same values)."""
    table = _CLAMP if lut is None else _CLAMP[np.asarray(lut, np.uint8)]
    if labels.dtype == np.uint8 and labels.ndim == 2 and labels.size:
        import cv2

        out = cv2.LUT(np.ascontiguousarray(labels), table)
    else:
        mapped = labels if lut is None else np.asarray(lut)[labels]
        out = np.minimum(mapped, MAX_BOXES).astype(np.uint8)
    return PartMasks(frame_id=frame_id, capture_ns=capture_ns, stamps=stamps, labels=out)
