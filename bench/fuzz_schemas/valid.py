"""Valid messages of every :mod:`rt.messages` type, with absurd but legal content (any finite
floats, the largest extents, MAX_STAMPS stamps, duplicate part ids): the seeds the message
schemas mangle, and what the stage, VMC and recording schemas feed as well-formed input.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rt import messages as m

u64 = st.sampled_from([0, 1, 2**63, 2**64 - 1]) | st.integers(0, 2**64 - 1)
ns = st.sampled_from([0, 1, 2**62, 2**63 - 1]) | st.integers(0, 2**63 - 1)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
_stamp = st.tuples(st.text(min_size=1, max_size=8) | st.just("s" * m.MAX_STAGE_CHARS), ns)
stamps = (st.lists(_stamp, max_size=3).map(tuple)
          | st.just(tuple((f"stage{i}", i) for i in range(m.MAX_STAMPS))))


def _data_common() -> dict[str, st.SearchStrategy]:
    return {"frame_id": u64, "capture_ns": ns, "stamps": stamps}


def _control_common() -> dict[str, st.SearchStrategy]:
    return {"control_id": u64, "sent_ns": ns}


@st.composite
def _video(draw: st.DrawFn) -> m.VideoFrame:
    w, h = draw(st.integers(1, 16)), draw(st.integers(1, 8))
    fmt = draw(st.sampled_from(sorted(m.PIXEL_FORMATS)))
    c = m.PIXEL_FORMATS[fmt]
    px = np.frombuffer(draw(st.binary(min_size=h * w * c, max_size=h * w * c)), np.uint8)
    depth = None
    if draw(st.booleans()):
        raw = draw(st.binary(min_size=2 * h * w, max_size=2 * h * w))
        depth = np.frombuffer(raw, "<u2").reshape(h, w)
    return m.VideoFrame(**draw(st.fixed_dictionaries(_data_common())), width=w, height=h,
                        pixel_format=fmt, pixels=px.reshape(h, w, c), depth=depth)


@st.composite
def _masks(draw: st.DrawFn) -> m.PartMasks:
    if draw(st.integers(0, 9)):
        h, w = draw(st.integers(1, 24)), draw(st.integers(1, 24))
        raw = draw(st.binary(min_size=h * w, max_size=h * w))
        labels = (np.frombuffer(raw, np.uint8) % (m.MAX_BOXES + 1)).reshape(h, w)
    else:  # the largest extents, one label
        shape = draw(st.sampled_from([(1, m.MAX_WIDTH), (m.MAX_HEIGHT, 1), (64, 64)]))
        labels = np.full(shape, draw(st.integers(0, m.MAX_BOXES)), np.uint8)
    return m.PartMasks(**draw(st.fixed_dictionaries(_data_common())), labels=labels)


@st.composite
def _tracks(draw: st.DrawFn) -> m.PointTracks:
    common = draw(st.fixed_dictionaries(_data_common()))
    if draw(st.integers(0, 9)):
        n = draw(st.integers(0, 24))
        return m.PointTracks(**common,
                             points=draw(hnp.arrays(np.float32, (n, 2), elements=f32)),
                             part_ids=draw(hnp.arrays(np.uint8, (n,),
                                                      elements=st.integers(0, 7))),
                             visible=draw(hnp.arrays(np.bool_, (n,))))
    n = m.MAX_TRACKS  # the most points a message may carry
    return m.PointTracks(**common, points=np.full((n, 2), draw(f32), np.float32),
                         part_ids=np.full(n, draw(st.integers(0, 7)), np.uint8),
                         visible=np.full(n, draw(st.booleans())))


@st.composite
def boxes(draw: st.DrawFn, capture_ns: st.SearchStrategy = ns) -> m.BoxFrame:
    """Valid BoxFrames with absurd content: any finite corners (degenerate, 3e38), duplicate
    part ids, K = 0..8."""
    k = draw(st.integers(0, m.MAX_BOXES))
    corners = draw(hnp.arrays(np.float32, (k, 8, 3), elements=f32)
                   | st.builds(lambda v: np.full((k, 8, 3), v, np.float32), f32))
    return m.BoxFrame(frame_id=draw(u64), capture_ns=draw(capture_ns), stamps=draw(stamps),
                      corners=corners,
                      part_ids=draw(hnp.arrays(np.uint8, (k,), elements=st.integers(0, 7))),
                      valid=draw(hnp.arrays(np.bool_, (k,))),
                      confidence=draw(hnp.arrays(np.float32, (k,),
                                                 elements=st.floats(0, 1, width=32))))


def unit_quats(raw: np.ndarray) -> np.ndarray:
    """(N, 4) raw values in [-1, 1] -> unit quaternions (w kept away from 0), float32."""
    q = raw.astype(np.float64)
    q[:, 0] += 2.0
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


@st.composite
def skeletons(draw: st.DrawFn, capture_ns: st.SearchStrategy = ns) -> m.SkeletonFrame:
    unit = st.floats(-1, 1, width=32)
    return m.SkeletonFrame(
        frame_id=draw(u64), capture_ns=draw(capture_ns), stamps=draw(stamps),
        positions=draw(hnp.arrays(np.float32, (m.NUM_JOINTS, 3), elements=f32)),
        rotations=unit_quats(draw(hnp.arrays(np.float32, (m.NUM_JOINTS, 4), elements=unit))),
        root_translation=draw(hnp.arrays(np.float32, (3,), elements=f32)),
        foot_contacts=draw(hnp.arrays(np.bool_, (4,))))


def _control(cls: type, **fields: st.SearchStrategy) -> st.SearchStrategy:
    return st.builds(cls, **_control_common(), **fields)


SHORT_TEXT = st.text(max_size=24)
VALID: dict[str, st.SearchStrategy] = {
    "video": _video(),
    "masks": _masks(),
    "tracks": _tracks(),
    "boxes": boxes(),
    "skeleton": skeletons(),
    "click": _control(m.Click, x=st.floats(0, m.MAX_WIDTH), y=st.floats(0, m.MAX_HEIGHT),
                      part=st.integers(m.GROUND_PART, m.MAX_PART_ID), frame_id=u64,
                      positive=st.booleans()),
    "text": _control(m.TextPrompt, text=SHORT_TEXT | st.sampled_from(
        ["x" * m.MAX_TEXT_CHARS, "é" * m.MAX_TEXT_CHARS, "\x00"])),
    "reset": _control(m.Reset),
    "keyframe": _control(m.Keyframe, label=st.text(max_size=m.MAX_LABEL_CHARS)),
    "rec_start": _control(m.RecordStart, name=st.from_regex(
        r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}", fullmatch=True)),
    "rec_stop": _control(m.RecordStop),
}
ANY_VALID = st.one_of(list(VALID.values()))
