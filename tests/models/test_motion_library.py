"""Motion library: a window is found again anywhere, in any slot order and facing; the file's
contract; the streaming generator starts from it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from distill.library_build import build_arrays, write_library
from distill.proxy_boxes import fit_boxes
from models import geometry as g
from models.diffusion import sample_from
from models.inference import ModelFileError, StreamingConfig, StreamingGenerator
from models.library_player import FADE, LibraryPlayer
from models.motion_library import (
    MOTION_ARRAYS,
    QUAT_BITS,
    LibraryFileError,
    MotionLibrary,
    box_samples,
    dequantize_quats,
    motion_features,
    quantize_quats,
    recent_frame,
    turn_samples,
)
from models.motion_repr import MOTION_DIM, Normalizer, WindowFrame, features_to_positions
from models.skeleton import CANONICAL
from tests.distill.fixtures import canonical_motion


def _clips(n: int = 4, t: int = 100) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for s in range(n):
        loc, root = canonical_motion(t=t, seed=s)
        out.append((root + np.array([s * 1.0, 0.0, -s * 0.5]), loc))
    return out


@pytest.fixture(scope="module")
def library_arrays() -> dict[str, np.ndarray]:
    return build_arrays(_clips())


def _library(arrays: dict[str, np.ndarray]) -> MotionLibrary:
    a = dict(arrays)
    meta = a.pop("meta")
    return MotionLibrary(a, int(meta[0]), int(meta[1]))


def _world_boxes(clip: int, last: int, yaw: float, shift: np.ndarray,
                 grouping: str = "puppet") -> tuple[np.ndarray, np.ndarray]:
    """Boxes (40, K, 8, 3) and joint positions (40, 22, 3) of a clip's 40 frames ending at
    ``last``, turned by ``yaw`` about +Y and moved by ``shift``."""
    root, loc = _clips()[clip]
    pos = CANONICAL.fk(loc, root)[0]
    r = g.axis_angle_to_matrix(np.array([0.0, yaw, 0.0]))
    sl = slice(last - 39, last + 1)
    boxes = fit_boxes(pos, grouping)[sl].astype(np.float64) @ r.T + shift
    return boxes, pos[sl] @ r.T + shift


@pytest.mark.parametrize(("yaw", "perm"), [(0.0, [0, 1, 2, 3, 4, 5]),
                                           (2.5, [5, 3, 1, 0, 2, 4]),
                                           (-1.2, [2, 0, 1, 5, 4, 3])])
def test_a_library_window_is_found_again_anywhere_in_any_slot_order(
        library_arrays: dict[str, np.ndarray], yaw: float, perm: list[int]) -> None:
    lib = _library(library_arrays)
    boxes, gt = _world_boxes(2, 60, yaw, np.array([3.0, 0.0, -2.0]))
    boxes = boxes[:, perm]
    valid = np.ones(boxes.shape[:2], bool)
    wf = WindowFrame.from_boxes(boxes, valid, heading=True)
    feats = lib.start(wf.corners_to_window(boxes, valid), valid)
    assert feats is not None and feats.shape == (40, MOTION_DIM)
    pos = wf.points_to_world(features_to_positions(feats))
    assert np.abs(pos - gt).max() < 0.02  # int8 quaternions, millimetre roots


def test_windows_it_cannot_serve_fall_back(library_arrays: dict[str, np.ndarray]) -> None:
    lib = _library(library_arrays)
    assert lib.box_counts == (1, 2, 3, 4, 6)
    boxes, _ = _world_boxes(1, 60, 0.0, np.zeros(3))
    valid = np.ones(boxes.shape[:2], bool)
    assert lib.start(boxes[:30], valid[:30]) is None  # shorter than the library's windows
    valid[10, 2] = False  # a box missing in one frame is left out: 5 boxes, none served
    assert lib.start(boxes, valid) is None
    assert lib.start(boxes[:, :4], np.ones((40, 4), bool)) is not None  # any 4 boxes match
    assert lib.serving(7) is None and lib.serving(4) == 4 and lib.serving(3) == 3


@pytest.mark.parametrize("grouping", ["body_arms", "upper_legs"])
def test_both_three_box_groupings_share_one_index(
        library_arrays: dict[str, np.ndarray], grouping: str) -> None:
    """The 3-box index holds both 3-box groupings, one block of entries each: a window of
    either is found again in its own block, and its clip plays on within that block."""
    lib = _library(library_arrays)
    boxes, gt = _world_boxes(1, 70, -0.7, np.array([0.5, 0.0, 0.5]), grouping=grouping)
    boxes = boxes[:, [2, 0, 1]]
    valid = np.ones(boxes.shape[:2], bool)
    wf = WindowFrame.from_boxes(boxes, valid, heading=True)
    entry, turned, cost = lib.match(wf.corners_to_window(boxes, valid), valid)[0]
    idx = lib._index_of(3)
    assert len(idx.blocks) == 2 and cost < 1e-3
    block = int(entry >= idx.blocks[1])
    assert block == ["body_arms", "upper_legs"].index(grouping)
    assert idx.last[entry] == lib.clip_start[1] + 70
    nxt = lib.entry_ending(idx.last[entry] + 5, 3, like=entry)
    assert nxt == entry + 1 and lib.entry_ending(idx.last[entry] + 2, 3, like=entry) is None
    feats = lib.start(wf.corners_to_window(boxes, valid), valid)
    pos = wf.points_to_world(features_to_positions(feats))
    assert np.abs(pos - gt).max() < 0.02


@pytest.mark.parametrize("perm", [[0, 1, 2, 3, 4], [3, 0, 4, 2, 1]])
def test_five_boxes_are_matched_into_the_six_box_index(
        library_arrays: dict[str, np.ndarray], perm: list[int]) -> None:
    """A 5-box puppet (head and torso one box, four limbs: no index of its own) is matched
    into the 6-box index with a slot left free (INJECT), and finds its clip again."""
    lib = _library(library_arrays)
    assert lib.serving(5) == 6
    boxes, gt = _world_boxes(3, 75, 1.1, np.array([-1.0, 0.0, 2.0]), grouping="core_limbs")
    boxes = boxes[:, perm]
    valid = np.ones(boxes.shape[:2], bool)
    wf = WindowFrame.from_boxes(boxes, valid, heading=True)
    feats = lib.start(wf.corners_to_window(boxes, valid), valid)
    assert feats is not None
    pos = wf.points_to_world(features_to_positions(feats))
    # the head-and-torso box goes to the torso's slot: the clip is found and placed by the
    # other boxes (the torso box is not quite where the head-and-torso box is)
    assert np.linalg.norm(pos - gt, axis=-1).mean() < 0.01


@pytest.mark.parametrize("perm", [[0, 1, 2, 3, 4, 5], [4, 0, 5, 2, 1, 3]])
def test_a_window_with_parts_missing_at_times_is_found_in_the_puppets_own_index(
        library_arrays: dict[str, np.ndarray], perm: list[int]) -> None:
    """6 boxes, one missing for the whole window and one for half of it: with the puppet's
    box count (slots 6) the seen boxes are matched where seen, into the 6-box index, and the
    window is found again and placed where it was; without it, 4 boxes valid throughout."""
    lib = _library(library_arrays)
    boxes, gt = _world_boxes(3, 70, 1.1, np.array([-1.0, 0.0, 2.0]))
    boxes = boxes[:, perm]
    valid = np.ones(boxes.shape[:2], bool)
    valid[:, 2] = False
    valid[:20, 4] = False
    boxes[~valid] = 0.0  # a missing box's corners are never used
    wf = WindowFrame.from_boxes(boxes, valid, heading=True)
    local = wf.corners_to_window(boxes, valid)
    assert lib.served(valid, slots=6) == 6 and lib.served(valid) == 4
    q, mask, k = lib.query(local, valid, slots=6)
    assert k == 6 and q.shape == (4, 5, 9) and mask.shape == (4, 5) and not mask.all()
    found = lib.match(local, valid, slots=6)
    entry, turned, _ = found[0]
    last, turn, shift = lib.alignment(entry, turned, 6, q, mask)
    pos = wf.points_to_world(features_to_positions(motion_features(
        *lib.frames(last, turn, shift))))
    assert np.abs(pos - gt).max() < 0.03
    player = LibraryPlayer(lib)
    feats = player.start(boxes, valid, wf, slots=6)
    assert feats is not None and np.abs(wf.points_to_world(features_to_positions(feats))
                                        - gt).max() < 0.03


def test_turned_samples_are_the_turned_boxes() -> None:
    boxes, _ = _world_boxes(0, 50, 0.7, np.array([1.0, 0.0, 2.0]))
    wf = WindowFrame(np.array([1.0, 0.0, 2.0]), 0.4)
    want = box_samples(wf.corners_to_window(boxes, np.ones(boxes.shape[:2], bool)))
    got = turn_samples(box_samples(boxes), wf.shift, np.full(40, wf.yaw))
    assert np.allclose(got, want, atol=1e-5)


def test_the_file_round_trips_and_bad_files_name_the_problem(
        tmp_path: Path, library_arrays: dict[str, np.ndarray]) -> None:
    path = tmp_path / "library.npz"
    write_library(path, library_arrays)
    assert (tmp_path / "library_motion.npz").is_file()
    lib = MotionLibrary.load(path)
    boxes, _ = _world_boxes(3, 45, 0.3, np.zeros(3))
    valid = np.ones(boxes.shape[:2], bool)
    wf = WindowFrame.from_boxes(boxes, valid, heading=True)
    assert np.allclose(lib.start(wf.corners_to_window(boxes, valid), valid),
                       _library(library_arrays).start(wf.corners_to_window(boxes, valid),
                                                      valid))
    with pytest.raises(LibraryFileError, match="does not exist"):
        MotionLibrary.load(tmp_path / "none.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(LibraryFileError, match="cannot be read"):
        MotionLibrary.load(tmp_path / "bad.npz")
    write_library(tmp_path / "short.npz", library_arrays)
    (tmp_path / "short_motion.npz").unlink()
    with pytest.raises(LibraryFileError, match="short_motion.npz does not exist"):
        MotionLibrary.load(tmp_path / "short.npz")
    np.savez(tmp_path / "short_motion.npz", **{k: library_arrays[k] for k in MOTION_ARRAYS
                                                if k != "root"})
    with pytest.raises(LibraryFileError, match="'root'"):
        MotionLibrary.load(tmp_path / "short.npz")


def test_quantised_quaternions_stay_within_half_a_step() -> None:
    q = g.matrix_to_quat(g.random_rotation(np.random.default_rng(0), (50, 22)))
    starts = np.array([0, 20, 21, 50])  # clips of 20, 1 and 29 frames
    a = quantize_quats(q, starts)
    back = dequantize_quats(a["quat_delta"], a["quat_lo"], a["quat_hi"], starts)
    q = np.where(q[..., :1] < 0, -q, q)
    step = (q.max(0) - q.min(0)) / (2**QUAT_BITS - 1)
    assert np.all(np.abs(back - q) <= step / 2 + 1e-6)  # float32 ranges


def test_sample_from_denoises_the_noised_start_once() -> None:
    calls = []

    def den(x, t):  # noqa: ANN001, ANN202
        calls.append(int(t[0]))
        return x

    x = np.ones((2, 5, 3), np.float32)
    out = sample_from(den, x, 1, np.zeros_like(x))
    assert calls == [1] and np.allclose(out, x, atol=1e-3)
    with pytest.raises(ValueError, match="start step"):
        sample_from(den, x, 1000, x)


def _identity(x_t, t, history, hist_mask, text, keep, corners, valid):  # noqa: ANN001, ANN202
    """A 'model' whose answer is its input: from step 1 that is the library motion itself."""
    return x_t.copy()


@pytest.mark.parametrize("mode", ["play", "start"])
def test_the_streamer_publishes_the_library_motion(
        library_arrays: dict[str, np.ndarray], mode: str) -> None:
    """play: the library motion itself; start at step 1 with a model that answers its input:
    the same, plus step 1's noise. From the stream's first frame: its first, shorter windows
    come from the library's recent index."""
    norm = Normalizer(np.zeros(MOTION_DIM, np.float32), np.ones(MOTION_DIM, np.float32))
    cfg = StreamingConfig(history=0, context=39, steps=1, guidance=False, library=mode,
                          library_t=1)
    gen = StreamingGenerator(_identity, norm, cfg, scale=1.0, heading=True,
                             library=_library(library_arrays))
    root, loc = _clips()[1]
    r = g.axis_angle_to_matrix(np.array([0.0, 0.9, 0.0]))
    shift = np.array([0.5, 0.0, 0.5])
    gt = CANONICAL.fk(loc, root)[0] @ r.T + shift  # (100, 22, 3)
    boxes = fit_boxes(CANONICAL.fk(loc, root)[0], "puppet").astype(np.float64) @ r.T + shift
    out = []
    for i, c in enumerate(boxes):
        out += gen.push(i, i, c, np.ones(6, bool))
    assert len(out) == 100 and gen.library_windows == 100
    # a search every 5 windows (on a frame a library window ends on), the clip playing on in
    # between
    assert gen.player.searches == 100 // 5
    # each full window's last frame is the library's: library windows end every 5th frame, so
    # the clip played is up to 2 frames off the stream and placed by a fit to boxes a frame or
    # two off (this clip turns and walks fast: 2 cm a frame)
    last = np.array([o.positions for o in out])
    # (the stream's first frames are the clip's first, which no library window ends on: they
    # play other clips, and the switch at the first full window eases in over FADE frames)
    offs = [min(np.abs(last[f] - gt[f + d]).max() for d in range(-2, 3))
            for f in range(39 + FADE, 98)]
    assert max(offs) < 0.08 and np.mean(offs) < 0.05


def test_a_stream_is_served_by_the_library_from_its_first_frame(
        library_arrays: dict[str, np.ndarray]) -> None:
    """A stream that starts inside a library clip plays that clip from its first frame: the
    first, shorter windows are found by the recent index (sampled back from their last
    frame), and the first full window plays on without a switch."""
    norm = Normalizer(np.zeros(MOTION_DIM, np.float32), np.ones(MOTION_DIM, np.float32))
    cfg = StreamingConfig(history=0, context=39, steps=1, guidance=False, library="play")
    gen = StreamingGenerator(_identity, norm, cfg, scale=1.0, heading=True,
                             library=_library(library_arrays))
    root, loc = _clips()[2]
    r = g.axis_angle_to_matrix(np.array([0.0, -2.2, 0.0]))
    shift = np.array([-0.4, 0.0, 1.5])
    pos = CANONICAL.fk(loc, root)[0]
    gt = (pos @ r.T + shift)[45:95]  # (50, 22, 3): the stream starts at clip frame 45
    boxes = fit_boxes(pos, "puppet")[45:95].astype(np.float64) @ r.T + shift
    out = []
    for i, c in enumerate(boxes):
        out += gen.push(i, i, c, np.ones(6, bool))
    assert len(out) == len(gt) and gen.library_windows == len(gt)
    assert gen.player.switches == 0
    last = np.array([o.positions for o in out])
    offs = [min(np.abs(last[f] - gt[min(max(f + d, 0), len(gt) - 1)]).max()
                for d in range(-2, 3)) for f in range(len(gt))]
    assert max(offs) < 0.08 and np.mean(offs) < 0.05


@pytest.mark.parametrize("t", [1, 8, 20, 39])
def test_a_short_window_is_found_again_by_the_recent_index(
        library_arrays: dict[str, np.ndarray], t: int) -> None:
    """A window shorter than the library's (a stream's first) taken from a library clip,
    turned, moved and with its boxes in another slot order, is found again, and placed, in
    the frame its last frame's boxes give (:func:`recent_frame`)."""
    lib = _library(library_arrays)
    for clip, last, yaw in ((2, 65, 2.5), (3, 90, -1.0), (0, 60, 0.3)):
        b, pos = _world_boxes(clip, last, yaw, np.array([0.3, 0.0, -0.7]))
        c, v = b[-t:][:, [3, 1, 0, 5, 2, 4]], np.ones((t, 6), bool)
        fr = recent_frame(c, v)
        local = fr.corners_to_window(c, v)
        entry, turned, cost = lib.match(local, v, slots=6)[0]
        q, mask, k = lib.query(local, v, 6)
        assert mask.shape == (len(lib.recent_offsets), 6) and mask[0].all()
        assert mask.sum(0).tolist() == [len(range(0, t, lib.every))] * 6
        found, turn, sh = lib.alignment(entry, turned, k, q, mask)
        assert found == lib.clip_start[clip] + last and cost < 1e-3
        placed = fr.points_to_world(CANONICAL.fk(*lib.frames(found, turn, sh)[::-1])[0])
        assert np.abs(placed[-t:] - pos[-t:]).max() < 0.002
    assert lib.served(np.ones((t, 6), bool)) is None  # without the puppet's box count


def test_a_generator_folder_that_asks_for_a_missing_library_says_so(tmp_path: Path) -> None:
    import json

    (tmp_path / "generator.json").write_text(json.dumps({"streaming": {"library": "play"}}))
    with pytest.raises(ModelFileError, match="library.npz does not exist.*library 'play'"):
        StreamingGenerator.load(tmp_path)
    with pytest.raises(ValueError, match="needs a motion library"):
        StreamingGenerator(_identity, Normalizer(np.zeros(MOTION_DIM), np.ones(MOTION_DIM)),
                           StreamingConfig(library="start"))
    with pytest.raises(ValueError, match="expected one of"):
        StreamingGenerator(_identity, Normalizer(np.zeros(MOTION_DIM), np.ones(MOTION_DIM)),
                           StreamingConfig(library="on"))
