"""Click prompts: which pixels belong to which part, and the ``--clicks`` syntax.

The user clicks one or more points on each part (1-8 parts) in the first frame, or in any later
frame to re-prompt a part or add one; optionally one click on the ground board. Every problem is
reported as a :class:`PromptError` whose message names what was wrong.

``--clicks`` syntax (shared by every command that takes clicks)::

    "head:120,80 body:150,200;160,210 ground:180,460"

Parts are separated by whitespace; each is ``name:x,y`` with more points of the same part joined
by ``;``. Coordinates are pixels of the full-resolution image (x right, y down, may be
fractional). Two names are reserved: ``ground`` is the optional click on the ground board (one
point, under the object), ``bg`` are optional clicks on things that are *not* the object
(e.g. the hands holding it; negative clicks, as in SAM). Part names are letters, digits, ``_``
and ``-``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

#: Most parts a prompt may name (the motion model's box encoder takes up to 8 boxes).
MAX_PARTS = 8
#: The reserved name of the ground-board click.
GROUND = "ground"
#: The reserved name of negative clicks (not the object).
BACKGROUND = "bg"
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


class PromptError(ValueError):
    """A prompt was malformed or does not fit the image; the message names the problem."""


@dataclass(frozen=True)
class PartPrompt:
    """Clicks on one part. points: (N, 2) float64 pixels (x, y), N >= 1."""

    name: str
    points: np.ndarray


@dataclass(frozen=True)
class Prompts:
    """The clicks of one prompting action, in part order.

    parts: the clicked parts (names unique); ground: optional (2,) pixel on the ground board;
    background: optional (M, 2) pixels that are not the object (negative clicks).
    """

    parts: tuple[PartPrompt, ...]
    ground: np.ndarray | None = None
    background: np.ndarray | None = None

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.parts]

    def validate(self, width: int, height: int) -> Prompts:
        """Check the clicks against an image of ``width`` x ``height`` pixels; returns self."""
        if not self.parts:
            raise PromptError("no parts clicked: give at least one 'name:x,y'")
        if len(self.parts) > MAX_PARTS:
            raise PromptError(f"{len(self.parts)} parts clicked; at most {MAX_PARTS} are allowed")
        seen: set[str] = set()
        for part in self.parts:
            if not _NAME.match(part.name):
                raise PromptError(f"part name {part.name!r}: use letters, digits, '_' or '-'")
            if part.name in (GROUND, BACKGROUND):
                raise PromptError(f"{part.name!r} is a reserved name ('{GROUND}': the ground "
                                  f"click, '{BACKGROUND}': negative clicks)")
            if part.name in seen:
                raise PromptError(f"duplicate part label {part.name!r}")
            seen.add(part.name)
            pts = np.asarray(part.points, dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
                raise PromptError(f"part {part.name!r} has no points")
            for x, y in pts:
                _check_inside(f"part {part.name!r}", x, y, width, height)
        if self.ground is not None:
            g = np.asarray(self.ground, dtype=np.float64).reshape(-1)
            if g.shape != (2,):
                raise PromptError("the ground click must be one point x,y")
            _check_inside("ground click", g[0], g[1], width, height)
        if self.background is not None:
            for x, y in np.asarray(self.background, dtype=np.float64).reshape(-1, 2):
                _check_inside("background click", x, y, width, height)
        return self


def _check_inside(what: str, x: float, y: float, width: int, height: int) -> None:
    if not (np.isfinite(x) and np.isfinite(y)):
        raise PromptError(f"{what}: point ({x}, {y}) is not a finite number")
    if not (0 <= x <= width - 1 and 0 <= y <= height - 1):
        raise PromptError(
            f"{what}: point ({x:g}, {y:g}) lies outside the {width}x{height} image "
            f"(x in [0, {width - 1}], y in [0, {height - 1}])"
        )


def parse_clicks(text: str) -> Prompts:
    """Parse the ``--clicks`` syntax (module docstring) into :class:`Prompts`.

    Raises :class:`PromptError` naming the offending token. Does not check image bounds: call
    :meth:`Prompts.validate` with the image size.
    """
    if not text or not text.strip():
        raise PromptError("no clicks given: expected e.g. 'head:120,80 body:150,200;160,210'")
    parts: list[PartPrompt] = []
    ground: np.ndarray | None = None
    background: np.ndarray | None = None
    for token in text.split():
        name, sep, rest = token.partition(":")
        if not sep or not name:
            raise PromptError(f"click {token!r}: expected 'name:x,y[;x,y...]'")
        points = []
        for chunk in rest.split(";"):
            if not chunk:
                continue
            xy = chunk.split(",")
            if len(xy) != 2:
                raise PromptError(f"part {name!r}: point {chunk!r} is not 'x,y'")
            try:
                points.append((float(xy[0]), float(xy[1])))
            except ValueError:
                raise PromptError(f"part {name!r}: point {chunk!r} is not two numbers") from None
        if not points:
            raise PromptError(f"part {name!r} has no points")
        if name == GROUND:
            if ground is not None or len(points) != 1:
                raise PromptError("give exactly one ground click 'ground:x,y'")
            ground = np.array(points[0], dtype=np.float64)
            continue
        if name == BACKGROUND:
            if background is not None:
                raise PromptError(f"give the negative clicks once: '{BACKGROUND}:x,y;x,y'")
            background = np.array(points, dtype=np.float64)
            continue
        if any(p.name == name for p in parts):
            raise PromptError(f"duplicate part label {name!r}")
        parts.append(PartPrompt(name, np.array(points, dtype=np.float64)))
    prompts = Prompts(tuple(parts), ground, background)
    if not parts:
        raise PromptError("no parts clicked (only ground/bg clicks): give at least one part")
    if len(parts) > MAX_PARTS:
        raise PromptError(f"{len(parts)} parts clicked; at most {MAX_PARTS} are allowed")
    return prompts


def format_clicks(prompts: Prompts) -> str:
    """Inverse of :func:`parse_clicks` (``%g`` coordinates)."""
    words = [f"{p.name}:" + ";".join(f"{x:g},{y:g}" for x, y in np.asarray(p.points))
             for p in prompts.parts]
    if prompts.ground is not None:
        words.append(f"{GROUND}:{prompts.ground[0]:g},{prompts.ground[1]:g}")
    if prompts.background is not None and len(prompts.background):
        words.append(f"{BACKGROUND}:" + ";".join(f"{x:g},{y:g}" for x, y in prompts.background))
    return " ".join(words)


def add_clicks_argument(parser, required: bool = True) -> None:  # noqa: ANN001 - argparse
    """The shared ``--clicks`` flag for any command that prompts parts."""
    parser.add_argument(
        "--clicks", required=required, type=str,
        help="part clicks in the first frame: 'head:120,80 body:150,200;160,210 [ground:x,y] "
             "[bg:x,y;x,y]' (name:x,y pixels, more points of a part joined by ';', 1-8 parts; "
             "the optional 'ground' click marks the ground under the object, 'bg' clicks mark "
             "what is not the object, e.g. the hands holding it)",
    )
