"""Procedural textures for the synthetic scene (deterministic from a seed).

Part faces get a distinct base colour per part with blotchy low-frequency variation, printed
patches, dots and stitched seams, so corner/feature trackers have something to hold on to;
the table gets a wood-like grain, the back wall a soft grey. All images are BGR uint8.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Distinct plush base colours (BGR), one per part index.
PART_COLOURS_BGR: tuple[tuple[int, int, int], ...] = (
    (60, 60, 200),  # red
    (200, 120, 40),  # blue
    (70, 170, 60),  # green
    (40, 200, 230),  # yellow
    (170, 70, 150),  # purple
    (40, 130, 240),  # orange
    (200, 200, 60),  # cyan
    (170, 120, 240),  # pink
)
#: Skin tone of the hand occluder (BGR).
SKIN_BGR = (120, 155, 215)
#: Texels per metre on part faces (1 texel = 1.25 mm).
TEXELS_PER_M = 800.0


def _low_freq(rng: np.random.Generator, h: int, w: int, cells: int = 5) -> np.ndarray:
    """(h, w) float32 smooth noise in about [-1, 1]."""
    small = rng.uniform(-1.0, 1.0, size=(cells, cells)).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def face_texture(rng: np.random.Generator, base_bgr: tuple[int, int, int],
                 size_m: tuple[float, float]) -> np.ndarray:
    """One textured face. size_m: (width, height) metres of the face -> (h, w, 3) uint8."""
    w = max(8, int(round(size_m[0] * TEXELS_PER_M)))
    h = max(8, int(round(size_m[1] * TEXELS_PER_M)))
    base = np.array(base_bgr, dtype=np.float32)
    tex = base[None, None, :] * (1.0 + 0.18 * _low_freq(rng, h, w)[..., None])
    tex = np.clip(tex, 0, 255).astype(np.uint8)
    n_shapes = max(6, int(w * h / 250))
    for _ in range(n_shapes):
        kind = rng.integers(0, 4)
        dark = rng.uniform() < 0.5
        colour = base * (rng.uniform(0.25, 0.55) if dark else 1.0) + (
            0 if dark else rng.uniform(60, 140))
        if rng.uniform() < 0.2:  # accent in a different hue
            colour = rng.uniform(20, 250, size=3)
        c = tuple(int(v) for v in np.clip(colour, 0, 255))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        s = int(rng.integers(3, max(4, min(w, h) // 4)))
        if kind == 0:
            cv2.rectangle(tex, (x, y), (x + s, y + int(rng.integers(3, s + 2))), c, -1)
        elif kind == 1:
            cv2.circle(tex, (x, y), max(2, s // 2), c, -1, lineType=cv2.LINE_AA)
        elif kind == 2:
            cv2.line(tex, (x, y), (x + int(rng.integers(-s, s)), y + int(rng.integers(-s, s))),
                     c, 2, lineType=cv2.LINE_AA)
        else:
            pts = rng.integers(-s, s, size=(3, 2)) + np.array([x, y])
            cv2.fillConvexPoly(tex, pts.astype(np.int32), c, lineType=cv2.LINE_AA)
    seam = tuple(int(v) for v in base * 0.45)
    cv2.rectangle(tex, (1, 1), (w - 2, h - 2), seam, 1)
    fine = rng.normal(0.0, 6.0, size=(h, w, 1)).astype(np.float32)
    return np.clip(tex.astype(np.float32) + fine, 0, 255).astype(np.uint8)


def box_textures(seed: int, part: int, half_extents: np.ndarray) -> list[np.ndarray]:
    """Six face textures of part ``part`` (face order of :func:`capture.scene.render.box_faces`).

    half_extents: (3,) metres. Face (axis a, sign s) spans the two other axes (b, c) =
    ((a + 1) % 3, (a + 2) % 3): texture width along b, height along c.
    """
    rng = np.random.default_rng([seed, part])
    base = PART_COLOURS_BGR[part % len(PART_COLOURS_BGR)]
    out = []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        for _sign in (-1, 1):
            out.append(face_texture(rng, base, (2 * half_extents[b], 2 * half_extents[c])))
    return out


def table_albedo(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Wood-like table colour at ground points. x, z: (...) world metres -> (..., 3) float32
    BGR in [0, 255]."""
    grain = np.sin(x * 160.0 + 3.0 * np.sin(z * 6.0) + 0.8 * np.sin(x * 11.0 + z * 4.0))
    ring = np.sin(x * 23.0 + 2.0 * np.sin(z * 3.0))
    k = (0.86 + 0.035 * grain + 0.05 * ring)[..., None]
    return (np.array([95.0, 140.0, 185.0], dtype=np.float32) * k).astype(np.float32)


def wall_albedo(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Back wall colour. x, y: (...) world metres -> (..., 3) float32 BGR in [0, 255]."""
    k = (0.9 + 0.05 * np.sin(x * 5.0 + y * 3.0))[..., None]
    return (np.array([190.0, 185.0, 175.0], dtype=np.float32) * k).astype(np.float32)


def skin_texture(seed: int, h: int, w: int) -> np.ndarray:
    """(h, w, 3) uint8 skin with gentle blotches (full-frame, for the hand occluder)."""
    rng = np.random.default_rng([seed, 999])
    k = 1.0 + 0.08 * _low_freq(rng, h, w, 9)[..., None]
    return np.clip(np.array(SKIN_BGR, dtype=np.float32) * k, 0, 255).astype(np.uint8)


#: The plush scene's one fabric colour (BGR): a light teddy beige.
PLUSH_BGR = (150, 188, 218)


def plush_face_texture(rng: np.random.Generator, size_m: tuple[float, float],
                       base_bgr: tuple[int, int, int] = PLUSH_BGR) -> np.ndarray:
    """One face of fur: the base colour with soft low-frequency shading, short fibre streaks
    and fine grain, no patches or seams. size_m: (width, height) metres -> (h, w, 3) uint8."""
    w = max(8, int(round(size_m[0] * TEXELS_PER_M)))
    h = max(8, int(round(size_m[1] * TEXELS_PER_M)))
    base = np.array(base_bgr, dtype=np.float32)
    shade = 1.0 + 0.07 * _low_freq(rng, h, w, 4)
    fibres = rng.normal(0.0, 1.0, size=(h, w)).astype(np.float32)
    angle = float(rng.uniform(0, 180))
    kernel = np.zeros((9, 9), np.float32)
    kernel[4, :] = 1.0 / 9.0
    rot = cv2.getRotationMatrix2D((4, 4), angle, 1.0)
    kernel = cv2.warpAffine(kernel, rot, (9, 9))
    fibres = cv2.filter2D(fibres, -1, kernel / max(float(kernel.sum()), 1e-6))
    fibres *= 1.0 / max(float(fibres.std()), 1e-6)
    k = shade + 0.05 * fibres
    tex = base[None, None, :] * k[..., None] + rng.normal(0.0, 3.0, size=(h, w, 1))
    return np.clip(tex, 0, 255).astype(np.uint8)


def plush_textures(seed: int, half_extents: np.ndarray) -> list[list[np.ndarray]]:
    """Every part's six faces in the same plush fabric (face order of
    :func:`capture.scene.render.box_faces`); half_extents (K, 3) metres."""
    out = []
    for part, half in enumerate(np.asarray(half_extents, dtype=np.float64)):
        rng = np.random.default_rng([seed, part, 17])
        faces = []
        for a in range(3):
            b, c = (a + 1) % 3, (a + 2) % 3
            for _sign in (-1, 1):
                faces.append(plush_face_texture(rng, (2 * half[b], 2 * half[c])))
        out.append(faces)
    return out


def photo_texture(seed: int, h: int, w: int) -> np.ndarray:
    """(h, w, 3) uint8 BGR busy photographic-looking scene: 1/f colour noise (surfaces,
    shading), many soft-edged shapes in saturated and skin/beige colours (prints, objects,
    hands: some close to the plush colour), fine sensor grain."""
    rng = np.random.default_rng([seed, 4242])
    img = np.zeros((h, w, 3), np.float32)
    for octave in range(1, 7):  # 1/f: larger structures are stronger
        cells = 2 ** octave
        small = rng.normal(0.0, 1.0, size=(cells, max(2, cells * w // h), 3)).astype(np.float32)
        img += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC) * (40.0 / octave)
    img += np.array(rng.uniform(70, 150, size=3), np.float32)
    n_shapes = max(40, h * w // 600)
    for _ in range(n_shapes):
        u = rng.uniform()
        if u < 0.15:
            colour = np.array(PLUSH_BGR, np.float64) * rng.uniform(0.8, 1.1)  # look-alikes
        elif u < 0.3:
            colour = np.array(SKIN_BGR, np.float64) * rng.uniform(0.8, 1.1)
        else:  # real scenes are mostly muted, with some saturated prints
            colour = rng.uniform(0, 255, size=3)
            colour = colour + rng.uniform(0.0, 0.7) * (colour.mean() - colour)
        c = tuple(float(v) for v in np.clip(colour, 0, 255))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        s = int(min(h, w) * 0.1 * rng.uniform(0.05, 1.0) ** 2) + 3  # many small, few large
        kind = rng.integers(0, 3)
        if kind == 0:
            cv2.ellipse(img, (x, y), (s, int(s * rng.uniform(0.3, 1.0))),
                        float(rng.uniform(0, 180)), 0, 360, c, -1, cv2.LINE_AA)
        elif kind == 1:
            pts = (rng.normal(0, s, size=(5, 2)) + [x, y]).astype(np.int32)
            cv2.fillPoly(img, [cv2.convexHull(pts)], c, cv2.LINE_AA)
        else:
            end = (x + int(rng.integers(-3 * s, 3 * s)), y + int(rng.integers(-3 * s, 3 * s)))
            cv2.line(img, (x, y), end, c, int(rng.integers(2, 7)), cv2.LINE_AA)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    light = 0.75 + 0.35 * cv2.resize(rng.uniform(0, 1, size=(3, 4)).astype(np.float32), (w, h),
                                     interpolation=cv2.INTER_CUBIC)  # uneven lighting
    img = img * light[..., None] + rng.normal(0.0, 3.0, size=(h, w, 1)).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)
