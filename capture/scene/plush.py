"""The "plush" synthetic scene: the failure real footage shows, with ground truth.

Like :class:`capture.sources.synthetic.SyntheticScene` (same puppet, camera, depth and ground
truth), but every part wears the same plush texture (one colour, fur grain, no printed
patches, no seams, :func:`capture.scene.textures.plush_textures`), silhouettes are soft
(a blurred band at the object's border, as fur and defocus give), and behind the puppet is a
busy photographic-looking background that moves every frame
(:func:`capture.scene.render.photo_background`): colour models cannot separate the parts
from each other, and a static background model cannot separate them from the scene.
"""

from __future__ import annotations

import cv2
import numpy as np

from capture.scene.render import BoxRenderer, PhotoBackground, soften_edges
from capture.scene.textures import plush_textures
from capture.sources.base import Grab
from capture.sources.synthetic import SyntheticScene


class PlushScene(SyntheticScene):
    """Same-texture parts over a moving photographic background (module docstring).

    Keywords as :class:`SyntheticScene`, plus ``pan_px`` (amplitude of the background's
    motion in pixels) and ``edge_sigma_px`` (softness of the silhouettes).
    """

    def __init__(self, *args: object, pan_px: float = 14.0, edge_sigma_px: float = 1.2,
                 **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        half = self.half_extents
        textures = plush_textures(self.seed, half)
        light_cam = self._boxes.light_cam
        self._boxes = BoxRenderer(self.intrinsics, half, textures, light_cam)
        h, w = self.intrinsics.height, self.intrinsics.width
        self._photo = PhotoBackground(w, h, seed=self.seed, pan_px=pan_px)
        self.edge_sigma_px = float(edge_sigma_px)

    def render_grab(self, frame_id: int) -> Grab:
        static = self.background
        self.background = self._photo.frame(frame_id / self.fps)
        try:
            g = super().render_grab(frame_id)
        finally:
            self.background = static
        obj = (g.gt.labels > 0).astype(np.uint8)
        image = soften_edges(g.image, obj, self.edge_sigma_px)
        image = cv2.GaussianBlur(image, (0, 0), 0.6)  # lens: nothing is pixel-sharp
        return Grab(image=image, depth=g.depth, world_from_camera=g.world_from_camera,
                    gt=g.gt, meta={**g.meta, "look": "plush"})
