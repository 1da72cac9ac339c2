"""The calibration checkerboard: its layout, its corner points and where it lies in the world.

Board frame (OpenCV's calibration convention): inner corner ``(i, j)`` (``i`` along the
``cols`` direction, ``j`` along ``rows``) sits at ``(i * square, j * square, 0)`` metres; the
board lies in its z = 0 plane. Corner ``k`` of a detection is ``(k % cols, k // cols)``.

Squares: the board has ``(cols + 1) x (rows + 1)`` squares; square ``(a, b)`` spans board
x in ``[(a - 1) * square, a * square]`` and y in ``[(b - 1) * square, b * square]``; it is black
when ``a + b`` is even, so the outer square diagonal from corner 0 is black. With one of
``cols``/``rows`` odd and the other even, the board is not symmetric under a half turn and this
fixes which end is corner 0 (see :func:`capture.calibration.detect_board`).

World placement (used by ground calibration and the synthetic scene): the board lies flat on
the ground with corner 0 at the world origin, board x along world +X and board y along world
+Z, so board z points down (world -Y): ``world_from_board = WORLD_FROM_BOARD``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: (4, 4) world_from_board for a board lying on the ground (x -> +X, y -> +Z, z -> -Y).
WORLD_FROM_BOARD: np.ndarray = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


@dataclass(frozen=True)
class Checkerboard:
    """A printed checkerboard. cols, rows: inner corners; square: edge length in metres;
    margin: white paper border around the squares, metres."""

    cols: int = 9
    rows: int = 6
    square: float = 0.025
    margin: float = 0.015

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise ValueError(f"Checkerboard: need at least 2x2 inner corners, got "
                             f"{self.cols}x{self.rows}")
        if not self.square > 0:
            raise ValueError(f"Checkerboard: square size must be > 0 m, got {self.square}")

    @staticmethod
    def parse(spec: str, square: float = 0.025) -> Checkerboard:
        """From ``"9x6"`` (inner corners, cols x rows); raises ValueError naming the spec."""
        try:
            c, r = (int(v) for v in spec.lower().split("x"))
        except ValueError:
            raise ValueError(f"board size {spec!r}: expected COLSxROWS inner corners, e.g. 9x6")\
                from None
        return Checkerboard(c, r, square)

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows) as OpenCV's patternSize."""
        return (self.cols, self.rows)

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    def object_points(self) -> np.ndarray:
        """(N, 3) float32 inner corners in the board frame, detection order (row-major)."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        pts = np.stack([i.ravel(), j.ravel(), np.zeros(self.n_corners)], axis=-1)
        return (pts * self.square).astype(np.float32)

    def world_corners(self) -> np.ndarray:
        """(N, 3) float64 inner corners in the world (board on the ground)."""
        p = self.object_points().astype(np.float64)
        return p @ WORLD_FROM_BOARD[:3, :3].T + WORLD_FROM_BOARD[:3, 3]

    def paper_extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) board-frame metres of the paper (squares plus margin)."""
        s, m = self.square, self.margin
        return (-s - m, self.cols * s + m, -s - m, self.rows * s + m)

    def shade(self, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
        """Reflectance in [0, 1] at board-frame points. bx, by: (...) metres -> (...) float32:
        0.08 on black squares, 0.92 on white squares and paper, NaN off the paper."""
        x0, x1, y0, y1 = self.paper_extent()
        a = np.floor(bx / self.square).astype(np.int64) + 1
        b = np.floor(by / self.square).astype(np.int64) + 1
        in_sq = (a >= 0) & (a <= self.cols) & (b >= 0) & (b <= self.rows)
        black = in_sq & ((a + b) % 2 == 0)
        out = np.where(black, 0.08, 0.92).astype(np.float32)
        on_paper = (bx >= x0) & (bx <= x1) & (by >= y0) & (by <= y1)
        return np.where(on_paper, out, np.float32(np.nan))
