"""Clicks: the --clicks syntax, its parser and the errors a user sees."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.prompts import MAX_PARTS, PartPrompt, PromptError, Prompts, format_clicks, parse_clicks


def test_parse_parts_points_and_ground() -> None:
    p = parse_clicks("head:120,80 body:150,200;160,210.5 ground:10,400 bg:5,5;6,7")
    np.testing.assert_allclose(p.background, [[5, 5], [6, 7]])
    assert p.names == ["head", "body"]
    np.testing.assert_allclose(p.parts[1].points, [[150, 200], [160, 210.5]])
    np.testing.assert_allclose(p.ground, [10, 400])
    assert p.validate(640, 480) is p


@pytest.mark.parametrize("text, words", [
    ("", "no clicks"),
    ("head", "expected 'name:x,y"),
    ("head:", "has no points"),
    ("head:1,2,3", "is not 'x,y'"),
    ("head:a,b", "not two numbers"),
    ("head:1,2 head:3,4", "duplicate part label 'head'"),
    ("ground:1,2", "only ground/bg clicks"),
    ("bg:1,2 head:3,3 bg:4,4", "negative clicks once"),
    ("ground:1,2;3,4 head:1,1", "exactly one ground click"),
    (" ".join(f"p{i}:1,1" for i in range(MAX_PARTS + 1)), "at most 8"),
])
def test_parse_errors_name_the_problem(text: str, words: str) -> None:
    with pytest.raises(PromptError, match=words):
        parse_clicks(text)


def test_validate_rejects_points_outside_the_image() -> None:
    with pytest.raises(PromptError, match=r"part 'body'.*\(700, 10\).*outside the 640x480"):
        parse_clicks("head:1,1 body:700,10").validate(640, 480)
    with pytest.raises(PromptError, match="ground click"):
        parse_clicks("head:1,1 ground:5,480").validate(640, 480)
    with pytest.raises(PromptError, match="background click"):
        parse_clicks("head:1,1 bg:-1,4").validate(640, 480)
    assert parse_clicks("head:639,479").validate(640, 480)


def test_validate_rejects_empty_duplicate_and_reserved_parts() -> None:
    with pytest.raises(PromptError, match="has no points"):
        Prompts((PartPrompt("a", np.zeros((0, 2))),)).validate(10, 10)
    with pytest.raises(PromptError, match="duplicate"):
        Prompts((PartPrompt("a", np.ones((1, 2))), PartPrompt("a", np.ones((1, 2))))).validate(
            10, 10)
    for name in ("ground", "bg"):
        with pytest.raises(PromptError, match="reserved"):
            Prompts((PartPrompt(name, np.ones((1, 2))),)).validate(10, 10)
    with pytest.raises(PromptError, match="no parts"):
        Prompts(()).validate(10, 10)


names = st.lists(st.from_regex(r"[a-z][a-z0-9_]{0,6}", fullmatch=True).filter(
    lambda n: n not in ("ground", "bg")), min_size=1, max_size=MAX_PARTS, unique=True)
coords = st.floats(0, 2000, allow_nan=False).map(lambda v: round(v, 2))


@settings(max_examples=40, deadline=None)
@given(names, st.data())
def test_format_parse_round_trip(part_names: list[str], data: st.DataObject) -> None:
    parts = tuple(PartPrompt(n, np.array(data.draw(st.lists(st.tuples(coords, coords),
                                                             min_size=1, max_size=3))))
                  for n in part_names)
    back = parse_clicks(format_clicks(Prompts(parts)))
    assert back.names == part_names
    for a, b in zip(parts, back.parts, strict=True):
        np.testing.assert_allclose(a.points, b.points)
