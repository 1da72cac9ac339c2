"""The monocular puppet model of :class:`capture.fitting.PartFitter` (its module docstring):
touching parts form a tree; standing parts (the root, a head) are steered to their upright
heading (outline and face shading, :mod:`capture.upright`) and held near their prompt height
above the ground; limbs turn with their parent, swung to their mask's direction, and are held
near their joint. :class:`PuppetModel` is a mixin of :class:`capture.fitting.PartFitter`: it
reads and moves the fitter's boxes (``parts``, ``parent``, ``cfg``: a
:class:`capture.fitting.FitConfig`, ``intr``, ``world_from_camera``) and re-anchors tracks
through its ``anchor``. Frames: world metres (+Y up), camera OpenCV.
"""

from __future__ import annotations

import cv2
import numpy as np

from capture.boxes import Measurement
from capture.silhouette import OutlineBox
from capture.tracking import LKTracker
from capture.upright import box_fit_at, shade_image, upright_outline_box
from models.geometry import (
    axis_angle_to_matrix,
    box_symmetries,
    invert_transform,
    make_transform,
    matrix_to_axis_angle,
    project_points,
    transform_points,
)

_SYMMETRIES = box_symmetries()


def _limb_axis(half: np.ndarray, ratio: float) -> int | None:
    """The long axis of a box with half extents half (3,) when it is a limb (at least ratio x
    each other one), else None."""
    i = int(np.argmax(half))
    return i if half[i] >= ratio * float(np.sort(half)[1]) else None


class PuppetModel:
    """The puppet model's methods of :class:`capture.fitting.PartFitter` (module docstring)."""


    def _tree(self, labels: np.ndarray) -> list[int]:
        """Parent of each part (-1: a root): parts whose masks come within 3 px of each other
        (``contact_min_px`` pixels) touch; from the part touching most others (ties: the
        larger), each part's parent is the part it was first reached from (breadth first)."""
        n = len(self.parts)
        touch = np.zeros((n, n), int)
        kernel = np.ones((7, 7), np.uint8)
        for k in range(n):
            m = (labels == k + 1).astype(np.uint8)
            if not m.any():
                continue
            ring = cv2.dilate(m, kernel) > 0
            touch[k] = np.bincount(labels[ring], minlength=n + 1)[1:n + 1]
        touch[np.arange(n), np.arange(n)] = 0
        adj = (touch >= self.cfg.contact_min_px) & (touch.T >= self.cfg.contact_min_px)
        area = np.bincount(labels.ravel(), minlength=n + 1)[1:n + 1]
        parent = [-1] * n
        seen = np.zeros(n, bool)
        for _ in range(n):
            rest = [k for k in range(n) if not seen[k] and self.parts[k] is not None]
            if not rest:
                break
            root = max(rest, key=lambda k: (int(adj[k].sum()), int(area[k])))
            seen[root] = True
            queue = [root]
            while queue:
                p = queue.pop(0)
                for c in np.flatnonzero(adj[p] & ~seen):
                    if self.parts[c] is None:
                        continue
                    seen[c] = True
                    parent[int(c)] = p
                    queue.append(int(c))
        return parent

    def _order(self) -> list[int]:
        """Parts with a parent, parents before children."""
        out, done = [], {k for k, p in enumerate(self.parent) if p < 0}
        while True:
            new = [k for k, p in enumerate(self.parent) if p >= 0 and k not in done and p in done]
            if not new:
                return out
            out += new
            done.update(new)

    def settle(self, labels: np.ndarray, tracker: LKTracker,
               image: np.ndarray | None = None) -> list[int]:
        """Monocular prompt (``articulate``): the puppet model's starting boxes (FitConfig).
        The root, unless started from its own outline, gets the upright box that fits its
        outline (:func:`capture.upright.upright_outline_box`); every other part is turned
        like its parent (a limb then swung to its mask's direction) and given the centre and
        extents that fit its outline in that orientation; their tracks are re-anchored.
        image (H, W, 3) uint8: this frame, for the root's face shading (``upright``).
        Returns the parts whose box changed."""
        if not self.cfg.articulate or self.cfg.outline_init is None:
            return []
        self.parent = self._tree(labels)
        cam_from_world = invert_transform(self.world_from_camera)
        labels, kmat = self._crop(labels)
        shade = self._shade_crop(image, labels, kmat)
        changed = []
        for k in [k for k, p in enumerate(self.parent) if p < 0] + self._order():
            box = self.parts[k]
            if box is None or self._outlined[k] or (self.parent[k] < 0 and k not in self.parent):
                continue  # (a part touching none: no puppet)
            mask = labels == k + 1
            cam = cam_from_world @ box.world_from_part
            z = float((cam @ np.append((box.lo + box.hi) / 2, 1.0))[2])
            if z <= 0.05:
                continue
            if self.parent[k] < 0:
                got = self._upright(k, labels, kmat, z, cam_from_world, shade)
            else:
                par = self.parts[self.parent[k]]
                rot = cam_from_world[:3, :3] @ par.world_from_part[:3, :3]
                got = box_fit_at(kmat, mask, rot, z, self.cfg.outline_init, self.cfg.silhouette)
                if got is not None and _limb_axis(got.half, self.cfg.limb_ratio) is not None:
                    swung = self._swing(rot, _limb_axis(got.half, self.cfg.limb_ratio),
                                        got.pose[:3, 3], mask, kmat)
                    if swung is not None:
                        got = box_fit_at(kmat, mask, swung, z, self.cfg.outline_init,
                                         self.cfg.silhouette)
            if got is None:
                continue
            box.world_from_part = self.world_from_camera @ got.pose
            box.lo, box.hi = -got.half, got.half
            self.anchor(k, tracker, None)
            changed.append(k)
        self._remember_rel()
        self._height = {k: float(self._centre(k, self.parts[k].world_from_part)[1])
                        for k in range(len(self.parts)) if self._stands(k)}
        self._joint = {k: transform_points(invert_transform(self.parts[p].world_from_part),
                                           self._centre(k, self.parts[k].world_from_part)[None])[0]
                       for k, p in enumerate(self.parent)
                       if p >= 0 and self.parts[k] is not None and self.parts[p] is not None}
        return changed

    def _centre(self, k: int, pose: np.ndarray) -> np.ndarray:
        """Part k's box centre (3,) world at pose (4, 4) world_from_part."""
        box = self.parts[k]
        return (pose @ np.append((box.lo + box.hi) / 2, 1.0))[:3]

    def _crop(self, labels: np.ndarray, margin_px: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """(labels over the parts' bounding box + margin_px, the intrinsics matrix (3, 3) of
        that crop): the puppet model's mask work at a fraction of the image."""
        x, y, w, h = cv2.boundingRect(labels)
        x0, y0 = max(x - margin_px, 0), max(y - margin_px, 0)
        kmat = self.intr.matrix.copy()
        kmat[0, 2] -= x0
        kmat[1, 2] -= y0
        return labels[y0:y + h + margin_px, x0:x + w + margin_px], kmat

    def _shade_crop(self, image: np.ndarray | None, labels: np.ndarray, kmat: np.ndarray
                    ) -> np.ndarray | None:
        """The image over the crop of :meth:`_crop` (labels crop, its intrinsics kmat) as the
        shading cost reads it (:func:`capture.upright.shade_image`), or None (no image, or
        shading off)."""
        if image is None or not self.cfg.upright.shading:
            return None
        if image.shape[:2] != (self.intr.height, self.intr.width):
            raise ValueError(f"PartFitter: image {image.shape[:2]} is not the camera's "
                             f"{(self.intr.height, self.intr.width)}")
        x0 = int(round(self.intr.cx - kmat[0, 2]))
        y0 = int(round(self.intr.cy - kmat[1, 2]))
        h, w = labels.shape
        return shade_image(np.ascontiguousarray(image[y0:y0 + h, x0:x0 + w]), self.cfg.upright)

    def _upright(self, k: int, labels: np.ndarray, kmat: np.ndarray, z: float,
                 cam_from_world: np.ndarray, shade: np.ndarray | None = None,
                 near: np.ndarray | None = None) -> OutlineBox | None:
        """Root k's upright box from its outline (and its limbs': ``join_limbs``) at camera
        depth z and, given shade (the crop's image, :meth:`_shade_crop`), the face shading
        of it and of its limbs (:func:`capture.upright.upright_outline_box`); labels and
        kmat (3, 3) of one image or crop."""
        mask = labels == k + 1
        joined = [self._joined(j, labels, cam_from_world) for j, p in enumerate(self.parent)
                  if p == k] if self.cfg.join_limbs else []
        shaded = []
        if shade is not None:
            for j, p in enumerate(self.parent):
                box = self.parts[j]
                if p != k or box is None or _limb_axis(box.half, self.cfg.limb_ratio) is None:
                    continue
                zj = float((cam_from_world @ box.world_from_part
                            @ np.append((box.lo + box.hi) / 2, 1.0))[2])
                if zj > 0.05:
                    shaded.append((labels == j + 1, zj))
        return upright_outline_box(kmat, mask, z, cam_from_world[:3, :3],
                                   self.cfg.outline_init, (labels > 0) & ~mask,
                                   self.cfg.silhouette, self.cfg.upright,
                                   joined=[j for j in joined if j is not None],
                                   image=shade, shaded=shaded, near=near)

    def _steer_root(self, tracker: LKTracker, labels: np.ndarray,
                    meas: list[Measurement | None], image: np.ndarray | None = None) -> None:
        """Monocular puppet model per frame: each measured root's rotation is turned a share
        ``root_steer`` of the way to the upright box that fits its outline (the one of the
        box's symmetric frames nearest to it, if within ``root_steer_max_deg``): the tracks
        give the turn from frame to frame, the outline holds the heading against their drift
        (and against a wrong start). Its tracks are re-anchored on the turned box. image:
        this frame (H, W, 3) uint8, for the face shading."""
        cam_from_world = invert_transform(self.world_from_camera)
        labels, kmat = self._crop(labels)
        every = max(self.cfg.root_steer_every, 1)
        steer = [k for i, k in enumerate(k for k in range(len(self.parts)) if self._stands(k))
                 if meas[k] is not None and (self.frame_no - i) % every == 0]
        shade = self._shade_crop(image, labels, kmat) if steer else None
        for k in steer:
            box = self.parts[k]
            mid = (box.lo + box.hi) / 2
            cam = cam_from_world @ meas[k].pose
            z = float((cam @ np.append(mid, 1.0))[2])
            got = (self._upright(k, labels, kmat, z, cam_from_world, shade, cam[:3, :3])
                   if z > 0.05 else None)
            if got is None:
                continue
            r = cam[:3, :3]
            target = max((got.pose[:3, :3] @ m for m in _SYMMETRIES),
                         key=lambda t: np.trace(r.T @ t))
            turn = matrix_to_axis_angle(target @ r.T)
            turn_deg = float(np.degrees(np.linalg.norm(turn)))
            if turn_deg <= self.cfg.confirm_deg:
                self._agreed[k] = self.frame_no
            if turn_deg > self.cfg.root_steer_max_deg:
                continue
            r_new = axis_angle_to_matrix(self.cfg.root_steer * turn) @ r
            centre = (cam @ np.append(mid, 1.0))[:3]
            cam_new = make_transform(r_new, centre - r_new @ mid)
            m = meas[k]
            meas[k] = Measurement(self._turn(k, tracker, self.world_from_camera @ cam_new),
                                  m.quality, m.faces, m.n_points)

    def _hold_height(self, tracker: LKTracker, meas: list[Measurement | None]) -> None:
        """Monocular puppet model per frame: a standing part (:meth:`_stands`) stays at about
        the height above the ground it had at the prompt (a puppet walks or sits on the table;
        PnP from a few tracks on a small part gets its depth along the viewing ray wrong by
        10-25 cm): a measured one whose box centre is more than ``height_slack_m`` off that
        height slides a share ``hold_height`` of the way along its viewing ray to where it is
        back within it (its image stays where it is); its tracks are re-anchored."""
        cam = self.world_from_camera[:3, 3]
        for k, h0 in self._height.items():
            box, m = self.parts[k], meas[k]
            if box is None or m is None or m.n_points == 0:
                continue
            mid = (box.lo + box.hi) / 2
            c = (m.pose @ np.append(mid, 1.0))[:3]
            ray = c - cam
            off = float(c[1] - h0)
            if abs(off) <= self.cfg.height_slack_m or abs(ray[1]) < 0.2 * np.linalg.norm(ray):
                continue  # within the band, or a ray too flat to tell height from depth
            want = h0 + np.sign(off) * self.cfg.height_slack_m
            s = (want - cam[1]) / ray[1]  # c(s) = cam + s ray: c(1) = c
            if s <= 0.05 or abs(s - 1.0) * np.linalg.norm(ray) > self.cfg.height_max_m:
                continue
            pose = m.pose.copy()
            pose[:3, 3] += self.cfg.hold_height * (s - 1.0) * ray
            meas[k] = Measurement(self._turn(k, tracker, pose), m.quality, m.faces, m.n_points)

    def _hold_joints(self, tracker: LKTracker, meas: list[Measurement | None]) -> None:
        """Monocular puppet model per frame: a child hangs from its parent. Its box centre
        sat at a point of its parent's frame at the prompt (a joint turns it about a point
        near there); a measured child whose centre is more than ``joint_slack_m`` from the
        nearest point of its viewing ray to that point (its depth along the ray is what its
        own fit gets wrong) slides a share ``hold_joint`` of the way along its ray to within
        it; its tracks are re-anchored."""
        cam = self.world_from_camera[:3, 3]
        for k, rel in self._joint.items():
            p = self.parent[k]
            m, mp = meas[k], meas[p]
            if m is None or mp is None or self.parts[k] is None or self._stands(k):
                continue
            want = transform_points(mp.pose, rel[None])[0]
            c = self._centre(k, m.pose)
            ray = (c - cam) / np.linalg.norm(c - cam)
            near = cam + float((want - cam) @ ray) * ray
            d = float(np.linalg.norm(near - want))
            along = float(np.linalg.norm(c - near))  # how far along the ray it is off
            gap = float(np.hypot(d, along))
            if gap <= self.cfg.joint_slack_m or along <= 1e-9:
                continue
            # slide to where its distance from `want` is the slack (or to `near` if the ray
            # passes further off than that), a share hold_joint of the way
            keep = np.sqrt(max(self.cfg.joint_slack_m ** 2 - d * d, 0.0))
            target = near + (c - near) * (keep / along)
            pose = m.pose.copy()
            pose[:3, 3] += self.cfg.hold_joint * (target - c)
            meas[k] = Measurement(self._turn(k, tracker, pose), m.quality, m.faces, m.n_points)

    def _stands(self, k: int) -> bool:
        """Part k (with a box) stands upright in the puppet model: a root with children, or
        (``stand_children``) a child that is not a limb."""
        box = self.parts[k]
        if box is None:
            return False
        if self.parent[k] < 0:
            return k in self.parent
        return self.cfg.stand_children and _limb_axis(box.half, self.cfg.limb_ratio) is None

    def _turn(self, k: int, tracker: LKTracker, pose: np.ndarray) -> np.ndarray:
        """Put part k's box at pose (4, 4) world_from_part and anchor its tracks anew on it
        (their old anchors rest on the old box: the next PnP would turn it back).
        Returns pose."""
        self.parts[k].world_from_part = pose
        self.anchor(k, tracker, None)
        return pose

    def _joined(self, k: int, labels: np.ndarray, cam_from_world: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(mask, others, camera depth) of part k for its root's heading when its mask is a
        limb's (elongated: limb_mask_ratio), else None."""
        mask = labels == k + 1
        box = self.parts[k]
        if box is None or self._major_axis(mask) is None:
            return None
        z = float((cam_from_world @ box.world_from_part @ np.append((box.lo + box.hi) / 2,
                                                                    1.0))[2])
        return (mask, (labels > 0) & ~mask, z) if z > 0.05 else None

    def _major_axis(self, mask: np.ndarray) -> np.ndarray | None:
        """Unit image direction (2,) of the mask's major axis, or None when the mask is small
        (follow_min_px) or not elongated (limb_mask_ratio)."""
        m = cv2.moments(mask.view(np.uint8), binaryImage=True)
        if m["m00"] < self.cfg.follow_min_px:
            return None
        cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"]
        val, vec = np.linalg.eigh(cov + 1e-9 * np.eye(2))
        if val[1] < self.cfg.limb_mask_ratio ** 2 * max(val[0], 1e-9):
            return None
        return vec[:, 1]

    def _swing(self, rot: np.ndarray, axis: int, centre: np.ndarray, mask: np.ndarray,
               kmat: np.ndarray) -> np.ndarray | None:
        """The rotation rot (3, 3) camera_from_part turned without twist so that its axis
        ``axis`` lies in the plane of the camera centre and the mask's major axis (through
        the part's centre (3,) camera): the 3D direction nearest to the old one that images
        along the mask (kmat (3, 3): the intrinsics of the mask's image or crop). None when
        the mask is not elongated enough (limb_mask_ratio)."""
        major = self._major_axis(mask)
        if major is None:
            return None
        px = project_points(kmat, centre[None])[0]
        ends = np.stack([px, px + 10.0 * major])
        rays = np.concatenate([(ends - kmat[:2, 2]) / [kmat[0, 0], kmat[1, 1]],
                               np.ones((2, 1))], axis=1)
        n = np.cross(rays[0], rays[1])
        n /= max(np.linalg.norm(n), 1e-12)
        a = rot[:, axis]
        d = a - (a @ n) * n
        if np.linalg.norm(d) < 0.2:  # the axis points along the view: the mask cannot tell
            return None
        d /= np.linalg.norm(d)
        w = np.cross(a, d)
        ang = float(np.arctan2(np.linalg.norm(w), a @ d))
        if np.linalg.norm(w) < 1e-9:
            return rot
        return axis_angle_to_matrix(w / np.linalg.norm(w) * ang) @ rot

    def _remember_rel(self) -> None:
        """Each part's rotation in its parent's frame, from their current boxes."""
        for k, p in enumerate(self.parent):
            if p >= 0 and self.parts[k] is not None and self.parts[p] is not None:
                self._rel[k] = (self.parts[p].world_from_part[:3, :3].T
                                @ self.parts[k].world_from_part[:3, :3])

    def _articulate(self, tracker: LKTracker, labels: np.ndarray,
                    meas: list[Measurement | None]) -> None:
        """Monocular puppet model per frame: a limb measured with its parent turns with it (its
        rotation in the parent's frame from the last frame), swung to its mask's direction;
        its box centre stays where its own fit put it and its tracks are re-anchored."""
        cam_from_world = invert_transform(self.world_from_camera)
        labels, kmat = self._crop(labels)
        for k in self._order():
            p = self.parent[k]
            box = self.parts[k]
            if meas[k] is None or meas[p] is None or k not in self._rel:
                continue
            axis = _limb_axis(box.half, self.cfg.limb_ratio)
            if axis is None:
                continue
            r_world = self.parts[p].world_from_part[:3, :3] @ self._rel[k]
            mid = np.append((box.lo + box.hi) / 2, 1.0)
            centre_w = (meas[k].pose @ mid)[:3]
            rot = cam_from_world[:3, :3] @ r_world
            swung = self._swing(rot, axis, (cam_from_world @ np.append(centre_w, 1.0))[:3],
                                labels == k + 1, kmat)
            r_world = self.world_from_camera[:3, :3] @ (rot if swung is None else swung)
            box.world_from_part = meas[k].pose
            pose = self._turn(k, tracker, make_transform(r_world, centre_w - r_world @ mid[:3]))
            m = meas[k]
            meas[k] = Measurement(pose, m.quality, m.faces, m.n_points)
        self._remember_rel()
