"""Retrieval baseline: exact assignment, box-set matching, and recovery of a database window."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from distill.proxy_boxes import fit_boxes
from distill.retrieval import RetrievalBaseline, assignment_cost, box_descriptors, set_descriptor
from models import geometry as g
from models.skeleton import CANONICAL
from tests.distill.fixtures import canonical_motion


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 5), st.integers(0, 10_000))
def test_assignment_is_the_cheapest_permutation(k: int, seed: int) -> None:
    cost = np.random.default_rng(seed).random((3, k, k))
    want = [min(sum(c[i, p[i]] for i in range(k)) for p in itertools.permutations(range(k)))
            for c in cost]
    assert np.allclose(assignment_cost(cost), want)


def test_greedy_beyond_six_is_a_valid_matching() -> None:
    cost = np.random.default_rng(0).random((2, 7, 7))
    got = assignment_cost(cost)
    perms = [list(p) for p in itertools.permutations(range(7))]
    values = [{round(sum(c[i, p[i]] for i in range(7)), 9) for p in perms} for c in cost]
    for v, s in zip(got, values, strict=True):
        assert round(float(v), 9) in s  # the cost of some one-to-one matching
        assert v >= min(s) - 1e-9


def _clips(n: int = 4, t: int = 80) -> list[np.ndarray]:
    out = []
    for s in range(n):
        loc, root = canonical_motion(t=t, seed=s)
        out.append(CANONICAL.fk(loc, root + np.array([s * 1.0, 0.0, -s * 0.5]))[0])
    return out


def test_descriptors_ignore_slot_order() -> None:
    boxes = fit_boxes(_clips(1)[0][:40], "puppet")
    frames = np.arange(0, 40, 5)
    perm = [4, 2, 0, 5, 1, 3]
    assert np.allclose(set_descriptor(boxes, frames), set_descriptor(boxes[:, perm], frames))
    assert np.allclose(box_descriptors(boxes, frames)[perm],
                       box_descriptors(boxes[:, perm], frames))


def test_query_recovers_a_database_window_anywhere_and_in_any_slot_order() -> None:
    clips = _clips()
    r = RetrievalBaseline(clips, window=40, stride=20, yaws=4)
    gt = clips[2][20:60]
    yaw = g.axis_angle_to_matrix(np.array([0.0, np.pi / 2, 0.0]))  # on the database's yaw grid
    moved = gt @ yaw.T + np.array([3.0, 0.0, -2.0])
    boxes = fit_boxes(clips[2], "puppet")[20:60] @ yaw.T.astype(np.float32) + np.array(
        [3.0, 0.0, -2.0], np.float32)
    perm = [5, 3, 1, 0, 2, 4]
    out = r.query(boxes[:, perm], np.ones((40, 6), bool))
    assert out.shape == (40, 22, 3)
    assert np.abs(out - moved).max() < 1e-3


def test_query_skips_boxes_missing_in_the_window() -> None:
    clips = _clips()
    r = RetrievalBaseline(clips, window=40, stride=20, yaws=4)
    boxes = fit_boxes(clips[1], "banana")[0:40]
    valid = np.ones((40, 4), bool)
    out = r.query(boxes, valid)
    assert np.isfinite(out).all()
