"""Monocular puppet model: upright root heading from partial outlines, the part tree, limbs
swung at their joint."""

from __future__ import annotations

import cv2
import numpy as np

from capture.fitting import FitConfig, PartFitter
from capture.silhouette import OutlineInitConfig
from capture.types import CameraIntrinsics
from capture.upright import box_fit_at, upright_outline_box
from models.geometry import (
    axis_angle_to_matrix,
    box_symmetries,
    invert_transform,
    make_transform,
    project_points,
)
from tests.capture.scenes import box_silhouette

INTR = CameraIntrinsics.from_fov(640, 480)
PITCH = axis_angle_to_matrix(np.array([np.deg2rad(-30.0), 0.0, 0.0]))  # looking 30 deg down
UP = PITCH @ np.array([0.0, -1.0, 0.0])  # world up in the camera frame


def _camera_from_world_r() -> np.ndarray:
    x = np.cross(UP, PITCH[:, 2])
    x /= np.linalg.norm(x)
    return np.stack([x, UP, np.cross(x, UP)], axis=1)


def _sym_angle(a: np.ndarray, b: np.ndarray) -> float:
    best = max(float(np.trace(a.T @ b @ s)) for s in box_symmetries())
    return float(np.degrees(np.arccos(np.clip((best - 1) / 2, -1, 1))))


def _silhouette(camera_from_part: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(480, 640) bool silhouette of the box [-half, half] (the hull of its corners)."""
    return box_silhouette(INTR.matrix, camera_from_part, half)


def _standing(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A box standing upright (turned about gravity) 1 m in front of the camera, and a head
    box on top of it (in front in the image: it hides the body's top face and edges):
    (camera_from_body, body half, head mask)."""
    r = _camera_from_world_r() @ axis_angle_to_matrix(np.array([0.0, rng.uniform(0, 2 * np.pi),
                                                                 0.0]))
    half = np.array([rng.uniform(0.035, 0.05), rng.uniform(0.04, 0.06), rng.uniform(0.02, 0.035)])
    body = make_transform(r, [rng.uniform(-0.08, 0.08), rng.uniform(0.0, 0.08), 1.0])
    head_half = np.full(3, 0.032)
    head = make_transform(r @ axis_angle_to_matrix(np.array([0.0, rng.uniform(-0.4, 0.4), 0.0])),
                          body[:3, 3] + r[:, 1] * (half[1] + head_half[1]))
    return body, half, _silhouette(head, head_half)


def test_upright_heading_from_a_partly_hidden_outline() -> None:
    """A body box whose top is hidden by a head (20 random ones): its upright box from the
    outline left to it has the right heading (median under 4 deg, all under 10), its depth is
    kept and its extents come within 25 % in the median."""
    rng = np.random.default_rng(3)
    up_errs, sizes = [], []
    cfg = OutlineInitConfig()
    for _ in range(20):
        body, half, head = _standing(rng)
        mask = _silhouette(body, half) & ~head
        got = upright_outline_box(INTR.matrix, mask, 1.0, _camera_from_world_r(), cfg, head)
        assert got is not None and abs(got.pose[2, 3] - 1.0) < 1e-9
        up_errs.append(_sym_angle(got.pose[:3, :3], body[:3, :3]))
        sizes.append(np.abs(np.sort(got.half) / np.sort(half) - 1).max())
    assert np.median(up_errs) < 4.0 and max(up_errs) < 10.0
    assert np.median(sizes) < 0.25


def test_box_fit_gives_an_axis_along_the_view_the_thickness_prior() -> None:
    """A box facing the camera: the outline shows two extents (fitted within 10 %); the one
    along the view (it images along the up axis of a camera looking down) gets
    thickness_ratio x the smaller other one, not whatever the fit left it."""
    r = _camera_from_world_r()
    half = np.array([0.04, 0.05, 0.03])
    body = make_transform(r, [0.0, 0.05, 1.0])
    cfg = OutlineInitConfig()
    got = box_fit_at(INTR.matrix, _silhouette(body, half), r, 1.0, cfg)
    assert got is not None
    assert np.allclose(got.half[:2], half[:2], rtol=0.1)
    assert abs(got.half[2] - cfg.thickness_ratio * min(got.half[:2])) < 1e-6


def _fitter() -> PartFitter:
    wfc = invert_transform(make_transform(_camera_from_world_r(), np.zeros(3)))
    return PartFitter(FitConfig(), INTR, wfc)


def test_part_tree_from_touching_masks() -> None:
    """Torso, a head on it and two arms at its sides (not touching each other), and a block
    apart: the torso (touching most) is the root of the first four, the block its own root."""
    labels = np.zeros((480, 640), np.uint8)
    labels[200:260, 300:350] = 1  # torso
    labels[170:200, 310:340] = 2  # head
    labels[205:255, 288:300] = 3  # arm
    labels[205:255, 350:362] = 4  # arm
    labels[300:330, 500:530] = 5  # a block apart
    fit = _fitter()
    for _ in range(5):
        fit.add_part()
    fit.parts = [object()] * 5  # only whether a part has a box matters here
    assert fit._tree(labels) == [-1, 0, 0, 0, -1]


def test_limb_swings_to_its_mask_without_twist() -> None:
    """A limb turned like its parent, its long axis imaging 25 deg off its mask's: swung, the
    axis images along the mask; the swing turns about an axis across it (no twist)."""
    fit = _fitter()
    rot = _camera_from_world_r()
    centre = np.array([0.0, 0.05, 1.0])
    px = project_points(INTR.matrix, centre[None])[0]
    ang = np.deg2rad(25.0)
    d2 = np.array([np.sin(ang), np.cos(ang)])  # the mask's major axis, 25 deg from vertical
    mask = np.zeros((480, 640), np.uint8)
    a, b = px - 30 * d2, px + 30 * d2
    cv2.line(mask, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)), 1, 7)
    swung = fit._swing(rot, 1, centre, mask > 0, INTR.matrix)
    assert swung is not None
    uv = project_points(INTR.matrix, np.stack([centre, centre + 0.02 * swung[:, 1]]))
    img = (uv[1] - uv[0]) / np.linalg.norm(uv[1] - uv[0])
    assert abs(abs(img @ d2) - 1.0) < 1e-3  # along the mask (either sign)
    turn = swung @ rot.T
    axis = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0], turn[1, 0] - turn[0, 1]])
    assert abs(axis / np.linalg.norm(axis) @ rot[:, 1]) < 1e-6
    round_mask = np.zeros((480, 640), np.uint8)
    cv2.circle(round_mask, tuple(np.round(px).astype(int)), 20, 1, -1)
    assert fit._swing(rot, 1, centre, round_mask > 0, INTR.matrix) is None  # no direction


def test_standing_part_keeps_its_height_along_its_ray() -> None:
    """A standing root (a torso with a child) measured 12 cm too far along its viewing ray
    (its height above the ground 6 cm off): held, it slides back along the ray, half of the
    way to the height band around its prompt height (its image stays where it is); within
    the band, or a limb, nothing moves."""
    from capture.boxes import BoxConfig, Measurement, PartBox
    from capture.tracking import LKTracker

    fit = _fitter()
    for _ in range(2):
        fit.add_part()
    half = np.array([0.045, 0.05, 0.03])
    cam = fit.world_from_camera[:3, 3]
    centre = cam + fit.world_from_camera[:3, :3] @ np.array([0.0, 0.05, 1.0])
    root = PartBox(make_transform(np.eye(3), centre), -half, half, BoxConfig())
    limb_half = np.array([0.015, 0.045, 0.015])
    limb = PartBox(make_transform(np.eye(3), centre + [0.07, 0.0, 0.0]), -limb_half, limb_half,
                   BoxConfig())
    fit.parts = [root, limb]
    fit.parent = [-1, 0]
    assert fit._stands(0) and not fit._stands(1)  # the limb (elongated) does not stand
    fit._height = {0: float(centre[1])}
    ray = (centre - cam) / np.linalg.norm(centre - cam)
    far = make_transform(np.eye(3), centre + 0.12 * ray)
    meas = [Measurement(far, 0.5, None, 20), Measurement(limb.world_from_part, 0.5, None, 20)]
    fit._hold_height(LKTracker(), meas)
    moved = meas[0].pose[:3, 3]
    off = np.cross(moved - cam, ray)
    assert np.linalg.norm(off) < 1e-9  # still on the same ray: the same pixel
    slack = fit.cfg.height_slack_m
    want = (centre[1] + 0.12 * ray[1] - (centre[1] + np.sign(ray[1]) * slack))
    assert abs((far[1, 3] - moved[1]) - fit.cfg.hold_height * want) < 1e-9
    assert np.array_equal(meas[1].pose, limb.world_from_part)  # the limb is left alone
    near = make_transform(np.eye(3), centre + 0.5 * slack * np.array([0.0, 1.0, 0.0]))
    meas = [Measurement(near, 0.5, None, 20), None]
    fit._hold_height(LKTracker(), meas)
    assert np.array_equal(meas[0].pose, near)  # within the band


def test_limb_is_held_near_its_joint_along_its_ray() -> None:
    """A limb whose fit put it 15 cm too far along its viewing ray from where its parent's
    frame holds it: it slides back along the ray (its pixel stays), half of the way to within
    joint_slack_m of that point; a limb within the slack stays."""
    from capture.boxes import BoxConfig, Measurement, PartBox
    from capture.tracking import LKTracker

    fit = _fitter()
    for _ in range(2):
        fit.add_part()
    cam = fit.world_from_camera[:3, 3]
    centre = cam + fit.world_from_camera[:3, :3] @ np.array([0.0, 0.05, 1.0])
    half = np.array([0.045, 0.05, 0.03])
    limb_half = np.array([0.015, 0.045, 0.015])
    root = PartBox(make_transform(np.eye(3), centre), -half, half, BoxConfig())
    joint = centre + np.array([0.07, -0.02, 0.0])
    limb = PartBox(make_transform(np.eye(3), joint), -limb_half, limb_half, BoxConfig())
    fit.parts = [root, limb]
    fit.parent = [-1, 0]
    fit._joint = {1: joint - centre}  # root frame = world turned by identity
    ray = (joint - cam) / np.linalg.norm(joint - cam)
    far = make_transform(np.eye(3), joint + 0.15 * ray)
    meas = [Measurement(root.world_from_part, 0.5, None, 20), Measurement(far, 0.5, None, 20)]
    fit._hold_joints(LKTracker(), meas)
    moved = meas[1].pose[:3, 3]
    assert np.linalg.norm(np.cross(moved - cam, ray)) < 1e-9  # the same pixel
    slack = fit.cfg.joint_slack_m
    expect = fit.cfg.hold_joint * (0.15 - slack)
    assert abs(np.linalg.norm(far[:3, 3] - moved) - expect) < 1e-9
    close = make_transform(np.eye(3), joint + 0.5 * slack * ray)
    meas = [Measurement(root.world_from_part, 0.5, None, 20), Measurement(close, 0.5, None, 20)]
    fit._hold_joints(LKTracker(), meas)
    assert np.array_equal(meas[1].pose, close)
