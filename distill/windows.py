"""Training windows for the generator: motion features, history masks, proxy boxes, text.

A batch is built from random windows of ``window`` frames (20 fps) of the training clips:

* a random yaw about +Y (the boxes carry heading, so the model must read it from them);
* the window frame of :mod:`models.motion_repr`: x/z shifted so the anchor is the origin. With
  boxes the anchor is :func:`models.motion_repr.box_anchor_xz` (the boxes' centroid at the
  first frame with a box), exactly as the runtime computes it, and with ``heading`` the window
  is also turned to :func:`models.motion_repr.box_heading`; without boxes (the prior stage,
  or every box dropped) it is the root at the window's first frame plus Gaussian noise of
  ``anchor_noise_m``, unturned;
* a history prefix of random length (0 half the time, else 1..window-1 frames) given to the model
  as known frames, which is how the streaming sampler continues published motion;
* proxy boxes synthesised from the window's joints with the paper's augmentations
  (:mod:`distill.proxy_boxes`), for the ControlNet and direct stages, with each box's side
  (left/right part, :func:`distill.proxy_boxes.grouping_sides`) as a user's part names would
  give it: unknown for every box of a window with probability ``side_drop`` (parts not named,
  or named without a side), and for single boxes with ``side_box_drop``;
* text embeddings per clip, dropped with probability ``text_drop`` (classifier-free guidance).

Clips shorter than the window are padded with their last frame; ``frame_mask`` excludes the
padding from the losses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.motion_repr import MOTION_DIM, Normalizer, WindowFrame, motion_to_features
from models.skeleton import CANONICAL, foot_contacts


@dataclass
class ClipArrays:
    """One training clip at 20 fps: features (T, 139) unnormalised, positions (T, 22, 3),
    text embedding (384,) (zeros = no text)."""

    features: np.ndarray
    positions: np.ndarray
    text: np.ndarray


def clip_arrays(root: np.ndarray, local_rot: np.ndarray, text_emb: np.ndarray,
                fps: float = 20.0) -> ClipArrays:
    """root (T, 3), local_rot (T, 22, 3, 3) -> :class:`ClipArrays` (FK and foot contacts)."""
    pos = CANONICAL.fk(local_rot, root)[0]
    feats = motion_to_features(root, local_rot, foot_contacts(pos, fps))
    return ClipArrays(feats, pos.astype(np.float32), text_emb.astype(np.float32))


def _yaw(features: np.ndarray, positions: np.ndarray, angle: float,
         anchor_xz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotate a window about +Y by ``angle`` and shift x/z so ``anchor_xz`` (after rotation) is
    the origin: the window frame of that anchor turned by ``-angle``. features (T, 139),
    positions (T, 22, 3)."""
    wf = WindowFrame(np.array([anchor_xz[0], 0.0, anchor_xz[1]]), -angle)
    return wf.features_to_window(features), wf.points_to_window(positions).astype(np.float32)


class WindowSampler:
    """Random training batches. ``box_fn(positions (B, T, 22, 3), rng) -> (corners (B, T, K, 8,
    3), valid (B, T, K)[, sides (B, K)])`` synthesises proxy boxes (None for the prior stage)."""

    def __init__(self, clips: list[ClipArrays], normalizer: Normalizer, window: int = 40,
                 anchor_noise_m: float = 0.15, text_drop: float = 0.25, box_fn=None,  # noqa: ANN001
                 heading: bool = False, side_drop: float = 0.3,
                 side_box_drop: float = 0.15) -> None:
        if not clips:
            raise ValueError("WindowSampler: no training clips")
        self.clips = clips
        self.norm = normalizer
        self.window = window
        self.anchor_noise_m = anchor_noise_m
        self.text_drop = text_drop
        self.box_fn = box_fn
        self.heading = heading  # also turn each window to its boxes' heading (box_heading)
        self.side_drop, self.side_box_drop = side_drop, side_box_drop
        lengths = np.array([len(c.features) for c in clips], dtype=np.float64)
        # sample clips by how many windows they hold, so long clips are not under-used
        self.p = np.maximum(lengths - window + 1, 1.0)
        self.p /= self.p.sum()

    def batch(self, rng: np.random.Generator, size: int,
              window: int | None = None) -> dict[str, np.ndarray]:
        """Arrays: x0 (B, T, D) normalised; positions (B, T, 22, 3); history (B, T, D);
        hist_mask (B, T); frame_mask (B, T); text (B, 384); text_keep (B,); and, with box_fn,
        corners (B, T, K, 8, 3), valid (B, T, K) and sides (B, K) float32 in {-1, 0, 1}.
        ``window`` overrides the frame count T."""
        t = window or self.window
        feats = np.empty((size, t, MOTION_DIM), np.float32)
        pos = np.empty((size, t, 22, 3), np.float32)
        frame_mask = np.ones((size, t), np.float32)
        text = np.empty((size, self.clips[0].text.shape[0]), np.float32)
        idx = rng.choice(len(self.clips), size=size, p=self.p)
        anchors = np.empty((size, 2))  # root + noise: replaced by the boxes' anchor below
        for b, ci in enumerate(idx):
            c = self.clips[ci]
            n = len(c.features)
            s = int(rng.integers(0, max(n - t, 0) + 1))
            f, p = c.features[s:s + t], c.positions[s:s + t]
            if len(f) < t:  # pad short clips with their last frame
                frame_mask[b, len(f):] = 0.0
                f = np.concatenate([f, np.repeat(f[-1:], t - len(f), axis=0)])
                p = np.concatenate([p, np.repeat(p[-1:], t - len(p), axis=0)])
            anchors[b] = rng.normal(scale=self.anchor_noise_m, size=2)
            # yaw about the root's first position (kept there until the anchor is known)
            feats[b], pos[b] = _yaw(f, p, float(rng.uniform(0, 2 * np.pi)), f[0, [0, 2]])
            text[b] = c.text
        out: dict[str, np.ndarray] = {}
        if self.box_fn is not None:
            boxes = self.box_fn(pos, rng)
            corners, valid = boxes[0].astype(np.float32), boxes[1]
            sides = (np.asarray(boxes[2], np.float32) if len(boxes) > 2
                     else np.zeros((size, valid.shape[2]), np.float32))  # (B, K)
            sides[rng.random(size) < self.side_drop] = 0.0
            sides[rng.random(sides.shape) < self.side_box_drop] = 0.0
            for b in range(size):  # each window in its boxes' frame, as the runtime sees it
                wf = WindowFrame.from_boxes(corners[b], valid[b], self.heading, anchors[b])
                corners[b] = wf.corners_to_window(corners[b], valid[b])
                feats[b] = wf.features_to_window(feats[b])
                pos[b] = wf.points_to_window(pos[b])
            out["corners"], out["valid"], out["sides"] = corners, valid, sides
        else:
            shift = np.stack([anchors[:, 0], np.zeros(size), anchors[:, 1]], axis=1)
            feats[:, :, 0:3] -= shift[:, None].astype(np.float32)
            pos -= shift[:, None, None].astype(np.float32)
        x0 = self.norm.normalize(feats)
        hist_len = np.where(rng.random(size) < 0.5, 0, rng.integers(1, t, size=size))
        hist_mask = (np.arange(t)[None] < hist_len[:, None]).astype(np.float32)
        has_text = np.linalg.norm(text, axis=1) > 0
        text_keep = ((rng.random(size) >= self.text_drop) & has_text).astype(np.float32)
        out.update({"x0": x0, "positions": pos, "history": x0 * hist_mask[..., None],
                    "hist_mask": hist_mask, "frame_mask": frame_mask, "text": text,
                    "text_keep": text_keep})
        return out
