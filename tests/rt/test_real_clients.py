"""Real clients read our outputs: an independent VMC implementation decodes the live VMC
stream, and Blender imports the glTF export.

* VMC: PyPI ``vmcp`` (its own OSC layer on ``osc4py3``, nothing shared with the python-osc
  checks of tests/rt/publishers/test_vmc.py) receives what the publisher sends over a real
  UDP socket at 60 Hz; its events give the bone names (``vmcp.typing.Bone``, Unity's
  ``HumanBodyBones``: an unknown name fails to decode), rotations and the root, and FK of what
  it decoded, mirrored back from Unity's frame, must be our skeleton.
* glTF: where Debian's ``blender`` is installed (``.ci/run`` installs it), Blender imports the
  exported ``.glb`` headless (``--background --python-expr``) and prints the world position of
  every joint of the armature it built, per frame; they must be ours within 1 mm. (Blender
  3.4's own BVH importer fails on Python 3.11, so BVH stays checked by bvhio.)
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from models.skeleton import JOINT_NAMES
from rt.publishers.vmc import BONE_NAMES, VmcPublisher
from tests.rt.publishers.test_vmc import received_positions, skeleton_frame


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_vmcp_decodes_the_live_vmc_stream() -> None:
    pytest.importorskip("osc4py3")
    from vmcp.events import BoneTransformEvent, RelativeTimeEvent, RootTransformEvent, StateEvent
    from vmcp.facades import on_receive
    from vmcp.osc import OSC
    from vmcp.osc.backend.osc4py3 import as_comthreads as backend
    from vmcp.typing import Bone, ModelState

    port = _free_udp_port()
    events: list = []
    osc = OSC(backend)
    frame = skeleton_frame(7, time.monotonic_ns(), spread=1.0)
    with osc:
        rx = osc.create_receiver("127.0.0.1", port, "dancingbox-test").open()
        for kind in (RootTransformEvent, BoneTransformEvent, RelativeTimeEvent, StateEvent):
            on_receive(rx, kind, events.append)
        pub = VmcPublisher(("127.0.0.1", port), rate_hz=60.0, mode="hold")
        try:
            pub.send(frame)
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                osc.run()
                bones = {e.joint for e in events if isinstance(e, BoneTransformEvent)}
                if len(bones) == len(BONE_NAMES) and any(
                        isinstance(e, StateEvent) for e in events):
                    break
                time.sleep(0.005)
        finally:
            pub.close()
    bone_events = [e for e in events if isinstance(e, BoneTransformEvent)]
    roots = [e for e in events if isinstance(e, RootTransformEvent)]
    states = [e for e in events if isinstance(e, StateEvent)]
    assert roots and states and any(isinstance(e, RelativeTimeEvent) for e in events)
    # every bone we send is one of Unity's HumanBodyBones as vmcp knows them
    latest = {e.joint: e for e in bone_events}
    assert set(latest) == {Bone(n) for n in BONE_NAMES}
    assert states[-1].model_state == ModelState.LOADED
    root = roots[-1]
    assert root.joint == "root"
    # root: our root's ground point mirrored into Unity's left-handed frame (x -> -x), no
    # turn; the Hips carry the height above it
    r = frame.root_translation
    np.testing.assert_allclose([root.position.x, root.position.y, root.position.z],
                               [-r[0], 0.0, r[2]], atol=1e-6)
    np.testing.assert_allclose([root.rotation.x, root.rotation.y, root.rotation.z,
                                root.rotation.w], [0, 0, 0, 1])
    hips = latest[Bone.HIPS].position
    np.testing.assert_allclose([hips.x, hips.y, hips.z], [0.0, r[1], 0.0], atol=1e-6)
    for e in latest.values():  # unit quaternions, float32
        q = np.array([e.rotation.x, e.rotation.y, e.rotation.z, e.rotation.w])
        assert abs(np.linalg.norm(q) - 1.0) < 1e-5
    # FK of what vmcp decoded (Unity's frame), mirrored back, reproduces the skeleton
    msgs = [("/VMC/Ext/Root/Pos", ",sfffffff",
             ["root", root.position.x, root.position.y, root.position.z, root.rotation.x,
              root.rotation.y, root.rotation.z, root.rotation.w])]
    for name in BONE_NAMES:
        e = latest[Bone(name)]
        msgs.append(("/VMC/Ext/Bone/Pos", ",sfffffff",
                     [name, e.position.x, e.position.y, e.position.z, e.rotation.x,
                      e.rotation.y, e.rotation.z, e.rotation.w]))
    np.testing.assert_allclose(received_positions(msgs), frame.positions, atol=5e-5)


BLENDER_SCRIPT = r"""
import bpy, json, sys
path, out, fps = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.context.scene.render.fps = int(fps)  # the importer keys the animation at the scene's rate
bpy.ops.import_scene.gltf(filepath=path)
arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
scene = bpy.context.scene
act = arm.animation_data.action if arm.animation_data else None
first, last = (int(v) for v in act.frame_range) if act else (scene.frame_start, scene.frame_end)
frames = {}
for f in range(first, last + 1):
    scene.frame_set(f)
    frames[f] = {b.name: list(arm.matrix_world @ b.head) for b in arm.pose.bones}
json.dump({"fps": scene.render.fps / scene.render.fps_base, "first": first,
           "frames": frames}, open(out, "w"))
"""


@pytest.mark.skipif(shutil.which("blender") is None,
                    reason="Debian's blender is not installed (.ci/run installs it)")
def test_blender_imports_the_gltf_export_with_our_joint_positions(tmp_path: Path) -> None:
    from rt.gltf import write_gltf

    frames = [skeleton_frame(s, 10**9 + i * 50_000_000, spread=0.4)
              for i, s in enumerate(range(20, 30))]
    rot = np.stack([f.rotations for f in frames]).astype(np.float64)
    root = np.stack([f.root_translation for f in frames]).astype(np.float64)
    ours = np.stack([f.positions for f in frames]).astype(np.float64)  # FK of rot, root
    glb = tmp_path / "take.glb"
    write_gltf(glb, root, rot, 20.0)
    out = tmp_path / "blender.json"
    script = tmp_path / "read.py"
    script.write_text(BLENDER_SCRIPT)
    proc = subprocess.run(["blender", "--background", "--factory-startup", "--python",
                           str(script), "--", str(glb), str(out), "20"],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0 and out.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
    got = json.loads(out.read_text())
    assert got["fps"] == 20.0
    keys = sorted(got["frames"], key=int)
    assert len(keys) == len(frames), (len(keys), len(frames))
    worst = 0.0
    for i in range(len(frames)):
        joints = got["frames"][keys[i]]
        assert set(JOINT_NAMES) <= set(joints), sorted(joints)
        blender = np.array([joints[n] for n in JOINT_NAMES])  # Blender's frame: +Z up
        theirs = np.stack([blender[:, 0], blender[:, 2], -blender[:, 1]], axis=1)  # -> +Y up
        worst = max(worst, float(np.abs(theirs - ours[i]).max()))
    assert worst <= 1e-3, f"Blender's joints differ from ours by {worst * 1000:.2f} mm"
