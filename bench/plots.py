"""Benchmark plots drawn with OpenCV (a runtime dependency), so ``dancingbox bench`` writes its
PNGs on a runtime-only install (matplotlib is in the ``train`` extra only).

:func:`latency_figure` draws one run: a histogram of glass-to-output latency (left) and the
latency of every output frame over time (right), with p50/p95 lines and a title line of
figures; :func:`lines_figure` a line chart of a few named series (``bench soak``: p95 per
bucket, RSS per process). Images are (H, W, 3) uint8 BGR.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

WHITE = (255, 255, 255)
INK = (40, 40, 40)
GRID = (225, 225, 225)
GRID_DARK = (150, 150, 150)
BLUE = (180, 110, 30)
ORANGE = (20, 130, 240)
RED = (50, 50, 210)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def tick_step(lo: float, hi: float, n: int = 5) -> float:
    """A round step (1, 2, 2.5 or 5 x 10^k) giving about ``n`` ticks over [lo, hi]."""
    raw = max(hi - lo, 1e-9) / n
    mag = 10 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About ``n`` round tick values inside [lo, hi]."""
    step = tick_step(lo, hi, n)
    first = math.ceil(lo / step) * step
    return [round(first + i * step, 10) for i in range(int((hi - first) / step + 1e-9) + 1)]


class Axes:
    """A plot area inside ``img``: rect (x, y, w, h) pixels, data limits, labelled ticks."""

    def __init__(self, img: np.ndarray, rect: tuple[int, int, int, int],
                 xlim: tuple[float, float], ylim: tuple[float, float], *, title: str,
                 xlabel: str, ylabel: str) -> None:
        self.img, self.rect, self.xlim, self.ylim = img, rect, xlim, ylim
        x, y, w, h = rect
        for tx in nice_ticks(*xlim):
            px = self.px(tx, ylim[0])[0]
            cv2.line(img, (px, y), (px, y + h), GRID, 1)
            self.text(f"{tx:g}", (px - 10, y + h + 18), 0.42)
        for ty in nice_ticks(*ylim):
            py = self.px(xlim[0], ty)[1]
            cv2.line(img, (x, py), (x + w, py), GRID, 1)
            self.text(f"{ty:g}", (x - 42, py + 5), 0.42)
        cv2.rectangle(img, (x, y), (x + w, y + h), INK, 1)
        self.text(title, (x, y - 10), 0.5)
        self.text(xlabel, (x + w // 2 - 4 * len(xlabel), y + h + 40), 0.45)
        self.text(ylabel, (x + w - 8 * len(ylabel), y - 10), 0.42)

    def px(self, vx: float, vy: float) -> tuple[int, int]:
        """Data (vx, vy) -> pixel (column, row), clipped to the plot area."""
        x, y, w, h = self.rect
        fx = (vx - self.xlim[0]) / max(self.xlim[1] - self.xlim[0], 1e-9)
        fy = (vy - self.ylim[0]) / max(self.ylim[1] - self.ylim[0], 1e-9)
        return (int(round(x + w * min(max(fx, 0.0), 1.0))),
                int(round(y + h - h * min(max(fy, 0.0), 1.0))))

    def text(self, s: str, org: tuple[int, int], scale: float = 0.45,
             color: tuple[int, int, int] = INK) -> None:
        cv2.putText(self.img, s, org, FONT, scale, color, 1, cv2.LINE_AA)

    def vline(self, vx: float, color: tuple[int, int, int], label: str, row: int = 0) -> None:
        top, bottom = self.px(vx, self.ylim[1]), self.px(vx, self.ylim[0])
        cv2.line(self.img, top, bottom, color, 2)
        x = top[0] + 4 if top[0] < self.rect[0] + self.rect[2] - 90 else top[0] - 84
        self.text(label, (x, top[1] + 16 + 18 * row), 0.42, color)

    def hline(self, vy: float, color: tuple[int, int, int], label: str) -> None:
        left, right = self.px(self.xlim[0], vy), self.px(self.xlim[1], vy)
        cv2.line(self.img, left, right, color, 1)
        self.text(label, (right[0] - 80, right[1] - 4), 0.42, color)


def latency_figure(samples: Sequence[tuple[float, float]], title: str, *,
                   what: str = "glass-to-skeleton", x_max_ms: float | None = None,
                   target_ms: float | None = 100.0,
                   second: tuple[str, Sequence[tuple[float, float]]] | None = None,
                   size: tuple[int, int] = (1200, 430)) -> np.ndarray:
    """One run's figure: ``samples`` = (seconds since start, latency ms) per output frame;
    ``what`` names the latency; ``target_ms``: a goal line on the time plot; ``second``:
    (name, samples) of another stream drawn on the time plot too (e.g. the boxes)."""
    width, height = size
    img = np.full((height, width, 3), 255, np.uint8)
    cv2.putText(img, title, (20, 28), FONT, 0.5, INK, 1, cv2.LINE_AA)
    if not samples and second and second[1]:  # no headline frames: show the other stream
        cv2.putText(img, f"no {what} frames; showing {second[0]}", (20, 46), FONT, 0.45, RED, 1)
        (what, samples), second = second, None
    if not samples:
        cv2.putText(img, "no output frames were measured", (40, height // 2), FONT, 0.8, RED, 2)
        return img
    t = np.array([s[0] for s in samples], np.float64)
    ms = np.array([s[1] for s in samples], np.float64)
    extra = np.array(second[1], np.float64).reshape(-1, 2) if second else np.zeros((0, 2))
    p50, p95 = np.percentile(ms, [50, 95])
    if x_max_ms is None:  # the first round value above the slowest frame
        step = tick_step(0.0, float(ms.max()))
        x_max_ms = step * math.ceil(float(ms.max()) * 1.02 / step)
    top = float(x_max_ms)
    bins = np.linspace(0.0, top, 41)
    counts, _ = np.histogram(np.clip(ms, 0.0, top), bins)
    pw, ph = width // 2 - 110, height - 140
    hist = Axes(img, (70, 70, pw, ph), (0.0, top), (0.0, float(counts.max()) * 1.1),
                title="histogram", xlabel=f"{what} latency (ms)", ylabel="frames")
    for k, c in enumerate(counts):
        a, b = hist.px(bins[k], 0.0), hist.px(bins[k + 1], float(c))
        cv2.rectangle(img, (a[0] + 1, b[1]), (b[0] - 1, a[1]), BLUE, -1)
    hist.vline(p50, ORANGE, f"p50 {p50:.0f}")
    hist.vline(p95, RED, f"p95 {p95:.0f}", row=1)
    span = (float(t.min()), max(float(t.max()), float(t.min()) + 1.0))
    over = Axes(img, (width // 2 + 60, 70, pw, ph), span, (0.0, top), title="over time",
                xlabel="time since start (s)", ylabel="ms")
    for series, color in ((extra, ORANGE), (np.stack([t, ms], 1), BLUE)):
        if len(series):
            pts = np.array([over.px(a, b) for a, b in series], np.int32)
            cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, color, 1, cv2.LINE_AA)
    over.text(what, (width // 2 + 70, 90), 0.42, BLUE)
    if len(extra):
        over.text(second[0], (width // 2 + 70, 108), 0.42, ORANGE)
    if target_ms is not None and target_ms < top:
        over.hline(target_ms, RED, f"goal {target_ms:g}")
    return img


#: Line colours (BGR) of :func:`lines_figure`, in series order.
PALETTE = (BLUE, ORANGE, RED, (60, 160, 60), (150, 80, 160), (40, 90, 140), (160, 160, 40),
           (120, 120, 120))


def lines_figure(series: Sequence[tuple[str, Sequence[tuple[float, float]]]], title: str, *,
                 xlabel: str, ylabel: str, hline: tuple[float, str] | None = None,
                 vline: tuple[float, str] | None = None,
                 xlim: tuple[float, float] | None = None,
                 ylim: tuple[float, float] | None = None, markers: bool = False,
                 size: tuple[int, int] = (1200, 400)) -> np.ndarray:
    """A line chart: ``series`` = (name, [(x, y), ...]) each, drawn in :data:`PALETTE` order
    with a legend at the right; ``hline`` = (y, label) / ``vline`` = (x, label): reference
    lines; ``xlim``: the x range (default: the data's); ``ylim``: the y range (default 0 (or
    the lowest y) to a round value above the highest); ``markers``: a dot on every point (for
    a few points, e.g. one per bucket)."""
    width, height = size
    img = np.full((height, width, 3), 255, np.uint8)
    cv2.putText(img, title, (20, 28), FONT, 0.5, INK, 1, cv2.LINE_AA)
    pts = [(float(x), float(y)) for _, xy in series for x, y in xy if math.isfinite(y)]
    if not pts:
        cv2.putText(img, "no data", (40, height // 2), FONT, 0.8, RED, 2)
        return img
    xs, ys = [x for x, _ in pts], [y for _, y in pts]
    if ylim is None:
        lo = min(0.0, min(ys))
        hi = max([*ys, *([hline[0]] if hline else [])])
        step = tick_step(lo, hi)
        ylim = (lo, step * math.ceil(max(hi, lo + 1e-6) * 1.05 / step))
    if xlim is None:
        xlim = (min(xs), max(xs) if max(xs) > min(xs) else min(xs) + 1.0)
    legend_w = 190
    ax = Axes(img, (70, 60, width - 110 - legend_w, height - 120), xlim, ylim, title="",
              xlabel=xlabel, ylabel=ylabel)
    if hline is not None:
        ax.hline(hline[0], INK, hline[1])
    if vline is not None:
        ax.vline(vline[0], GRID_DARK, vline[1])
    for k, (name, xy) in enumerate(series):
        color = PALETTE[k % len(PALETTE)]
        good = [(x, y) for x, y in xy if math.isfinite(y)]
        line = np.array([ax.px(x, y) for x, y in good], np.int32).reshape(-1, 1, 2)
        if len(good) > 1:
            cv2.polylines(img, [line], False, color, 2, cv2.LINE_AA)
        if markers or len(good) == 1:
            for c in line.reshape(-1, 2):
                cv2.circle(img, (int(c[0]), int(c[1])), 4, color, -1, cv2.LINE_AA)
        y = 75 + 20 * k
        cv2.line(img, (width - legend_w - 10, y - 4), (width - legend_w + 14, y - 4), color, 3)
        ax.text(name, (width - legend_w + 20, y), 0.45, color)
    return img


def stack(images: Sequence[np.ndarray]) -> np.ndarray:
    """Images one above the other (padded to the widest with white)."""
    w = max(i.shape[1] for i in images)
    return np.vstack([np.pad(i, ((0, 0), (0, w - i.shape[1]), (0, 0)), constant_values=255)
                      for i in images])


def save_png(img: np.ndarray, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
    return path
