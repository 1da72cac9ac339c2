"""rt.messages: round trips, validation, hostile bytes, immutability, zero copy."""

import dataclasses
import math
import time
import zlib
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rt import messages as m
from rt.messages import (
    MAX_TEXT_CHARS,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    BoxFrame,
    Click,
    ControlMessage,
    DataMessage,
    Keyframe,
    MessageError,
    PartMasks,
    PointTracks,
    RecordStart,
    RecordStop,
    Reset,
    SkeletonFrame,
    TextPrompt,
    VideoFrame,
    decode,
    decode_single,
    encode,
    encode_single,
)

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# ------------------------------------------------------------------ strategies

u64 = st.integers(0, 2**64 - 1)
ns = st.integers(0, 2**63 - 1)
stamps = st.lists(st.tuples(st.text(min_size=1, max_size=12), ns), max_size=4).map(tuple)
f32 = st.floats(-1e4, 1e4, width=32, allow_subnormal=False)


def data_common() -> dict[str, Any]:
    return {"frame_id": u64, "capture_ns": ns, "stamps": stamps}


def control_common() -> dict[str, Any]:
    return {"control_id": u64, "sent_ns": ns}


@st.composite
def video_frames(draw: st.DrawFn) -> VideoFrame:
    w, h = draw(st.integers(1, 12)), draw(st.integers(1, 9))
    fmt = draw(st.sampled_from(sorted(m.PIXEL_FORMATS)))
    pixels = draw(hnp.arrays(np.uint8, (h, w, m.PIXEL_FORMATS[fmt])))
    depth = draw(st.none() | hnp.arrays(np.uint16, (h, w)))
    common = draw(st.fixed_dictionaries(data_common()))
    return VideoFrame(**common, width=w, height=h, pixel_format=fmt, pixels=pixels, depth=depth)


@st.composite
def part_masks(draw: st.DrawFn) -> PartMasks:
    shape = (draw(st.integers(1, 20)), draw(st.integers(1, 20)))
    labels = draw(hnp.arrays(np.uint8, shape, elements=st.integers(0, 8)))
    return PartMasks(**draw(st.fixed_dictionaries(data_common())), labels=labels)


@st.composite
def point_tracks(draw: st.DrawFn) -> PointTracks:
    n = draw(st.integers(0, 30))
    return PointTracks(
        **draw(st.fixed_dictionaries(data_common())),
        points=draw(hnp.arrays(np.float32, (n, 2), elements=f32)),
        part_ids=draw(hnp.arrays(np.uint8, (n,), elements=st.integers(0, 7))),
        visible=draw(hnp.arrays(np.bool_, (n,))),
    )


@st.composite
def box_frames(draw: st.DrawFn) -> BoxFrame:
    k = draw(st.integers(0, 8))
    return BoxFrame(
        **draw(st.fixed_dictionaries(data_common())),
        corners=draw(hnp.arrays(np.float32, (k, 8, 3), elements=f32)),
        part_ids=draw(hnp.arrays(np.uint8, (k,), elements=st.integers(0, 7))),
        valid=draw(hnp.arrays(np.bool_, (k,))),
        confidence=draw(hnp.arrays(np.float32, (k,), elements=st.floats(0, 1, width=32))),
    )


def unit_quaternions(raw: np.ndarray) -> np.ndarray:
    raw = raw.astype(np.float64)
    raw[:, 0] += 2.0  # keep the norm well away from zero
    return (raw / np.linalg.norm(raw, axis=1, keepdims=True)).astype(np.float32)


@st.composite
def skeleton_frames(draw: st.DrawFn) -> SkeletonFrame:
    unit = st.floats(-1, 1, width=32)
    return SkeletonFrame(
        **draw(st.fixed_dictionaries(data_common())),
        positions=draw(hnp.arrays(np.float32, (22, 3), elements=f32)),
        rotations=unit_quaternions(draw(hnp.arrays(np.float32, (22, 4), elements=unit))),
        root_translation=draw(hnp.arrays(np.float32, (3,), elements=f32)),
        foot_contacts=draw(hnp.arrays(np.bool_, (4,))),
    )


def control(cls: type[ControlMessage], **fields: st.SearchStrategy[Any]) -> st.SearchStrategy:
    return st.builds(cls, **control_common(), **fields)


STRATEGIES: dict[str, st.SearchStrategy[Any]] = {
    "video": video_frames(),
    "masks": part_masks(),
    "tracks": point_tracks(),
    "boxes": box_frames(),
    "skeleton": skeleton_frames(),
    "click": control(
        Click,
        x=st.floats(0, 4096),
        y=st.floats(0, 4096),
        part=st.integers(-1, 7),
        frame_id=u64,
        positive=st.booleans(),
    ),
    "text": control(TextPrompt, text=st.text(max_size=80)),
    "reset": control(Reset),
    "keyframe": control(Keyframe, label=st.text(max_size=64)),
    "rec_start": control(
        RecordStart, name=st.from_regex(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,20}", fullmatch=True)
    ),
    "rec_stop": control(RecordStop),
}
any_message = st.one_of(*STRATEGIES.values())


def assert_same(a: Any, b: Any) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray), f.name
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)
            assert not y.flags.writeable, f.name
        else:
            assert x == y and type(x) is type(y), f.name
    assert a == b


def header_of(msg: Any) -> dict[str, Any]:
    return msgpack.unpackb(encode(msg)[0], raw=False)


def repack(header: dict[str, Any], *extra: bytes) -> list[bytes]:
    return [msgpack.packb(header, use_bin_type=True), *extra]


def raises_field(field: str, fn: Callable[[], object]) -> MessageError:
    with pytest.raises(MessageError) as info:
        fn()
    assert info.value.field == field, str(info.value)
    assert str(info.value).startswith(f"{field}: ")
    return info.value


def ok_decode(fn: Callable[[], object]) -> None:
    """Hostile input: either a valid (re-encodable) message or MessageError."""
    try:
        msg = fn()
    except MessageError:
        return
    assert isinstance(msg, DataMessage | ControlMessage)
    decode(encode(msg))
    decode_single(encode_single(msg))


def small_video(depth: bool = True) -> VideoFrame:
    rng = np.random.default_rng(0)
    return VideoFrame(
        frame_id=7,
        capture_ns=123,
        stamps=(("cam", 125),),
        width=5,
        height=4,
        pixel_format="bgr8",
        pixels=rng.integers(0, 256, (4, 5, 3), dtype=np.uint8),
        depth=rng.integers(0, 5000, (4, 5), dtype=np.uint16) if depth else None,
    )


def small_boxes(k: int = 2) -> BoxFrame:
    return BoxFrame(
        frame_id=1,
        capture_ns=2,
        corners=np.arange(k * 24, dtype=np.float32).reshape(k, 8, 3),
        part_ids=np.arange(k, dtype=np.uint8) % 8,
        valid=np.ones(k, bool),
        confidence=np.full(k, 0.5, np.float32),
    )


def small_skeleton() -> SkeletonFrame:
    return SkeletonFrame(
        frame_id=1,
        capture_ns=2,
        positions=np.zeros((22, 3), np.float32),
        rotations=np.tile(np.float32([1, 0, 0, 0]), (22, 1)),
        root_translation=np.zeros(3, np.float32),
        foot_contacts=np.array([True, False, True, False]),
    )


def small_masks() -> PartMasks:
    labels = np.zeros((6, 7), np.uint8)
    labels[1:4, 2:5] = 3
    return PartMasks(frame_id=1, capture_ns=2, labels=labels)


SAMPLES: list[Any] = [
    small_video(),
    small_video(depth=False),
    small_masks(),
    small_boxes(),
    small_skeleton(),
    PointTracks(
        frame_id=1,
        capture_ns=2,
        points=np.float32([[1, 2], [3, 4]]),
        part_ids=np.uint8([0, 7]),
        visible=np.array([True, False]),
    ),
    Click(control_id=1, sent_ns=2, x=10.5, y=3.0, part=-1, frame_id=9),
    TextPrompt(control_id=1, sent_ns=2, text="a person waves"),
    RecordStart(control_id=3, sent_ns=4, name="take_01"),
    Reset(control_id=5, sent_ns=6),
]

# ------------------------------------------------------------------ registry


def test_registry_covers_every_type() -> None:
    assert set(MESSAGE_TYPES) == set(STRATEGIES)
    for tag, cls in MESSAGE_TYPES.items():
        assert cls.TAG == tag
        assert issubclass(cls, DataMessage) != issubclass(cls, ControlMessage)
    assert SCHEMA_VERSION == 1


def test_register_rejects_taken_tag() -> None:
    with pytest.raises(ValueError):
        m.register(Reset)


# ------------------------------------------------------------------ round trips


@pytest.mark.parametrize("tag", sorted(STRATEGIES))
@FAST
@given(data=st.data())
def test_round_trip(tag: str, data: st.DataObject) -> None:
    msg = data.draw(STRATEGIES[tag])
    assert_same(msg, decode(encode(msg)))
    assert_same(msg, decode([bytes(p) for p in encode(msg)]))
    assert_same(msg, decode_single(encode_single(msg)))


@FAST
@given(
    msg=st.one_of(*(STRATEGIES[t] for t in ("video", "boxes", "skeleton"))),
    stage=st.text(min_size=1, max_size=20),
    when=ns,
)
def test_with_stamp_keeps_capture_time(msg: DataMessage, stage: str, when: int) -> None:
    stamped = msg.with_stamp(stage, when)
    assert stamped.capture_ns == msg.capture_ns and stamped.frame_id == msg.frame_id
    assert stamped.stamps == (*msg.stamps, (stage, when))
    assert len(msg.stamps) == len(stamped.stamps) - 1  # original untouched
    back = decode(encode(stamped))
    assert back.stamps == stamped.stamps and back.capture_ns == msg.capture_ns


def test_with_stamp_defaults_to_now() -> None:
    before = time.monotonic_ns()
    stamped = small_boxes().with_stamp("fit")
    assert before <= stamped.stamps[-1][1] <= time.monotonic_ns()
    assert stamped.capture_ns == 2


def test_multipart_layout() -> None:
    parts = encode(small_video())
    assert len(parts) == 3 and isinstance(parts[0], bytes)
    assert [memoryview(p).nbytes for p in parts[1:]] == [4 * 5 * 3, 4 * 5 * 2]
    assert len(encode(small_video(depth=False))) == 2
    assert len(encode(small_boxes())) == 1
    header = header_of(small_video())
    assert header["v"] == SCHEMA_VERSION and header["t"] == "video"
    assert header["pixels"] == 1 and header["depth"] == 2
    assert isinstance(encode_single(small_video()), bytes)


def test_normalises_python_and_numpy_inputs() -> None:
    c = Click(control_id=np.uint64(3), sent_ns=1, x=4, y=np.float32(2.5), part=2, frame_id=1)
    assert type(c.x) is float and type(c.control_id) is int
    assert hash(c) == hash(decode(encode(c)))
    b = dataclasses.replace(small_boxes(), corners=np.zeros((2, 8, 3)))  # float64 -> float32
    assert b.corners.dtype == np.float32


# ------------------------------------------------------------------ hostile bytes


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda x: type(x).__name__)
def test_every_truncation_raises_message_error(msg: Any) -> None:
    parts = [bytes(p) for p in encode(msg)]
    for i, part in enumerate(parts):
        for n in range(len(part)):
            cut = [*parts[:i], part[:n], *parts[i + 1 :]]
            with pytest.raises(MessageError):
                decode(cut)
    for n in range(len(parts)):  # missing trailing parts
        with pytest.raises(MessageError):
            decode(parts[:n])
    with pytest.raises(MessageError):
        decode([*parts, b"extra"])
    single = encode_single(msg)
    for n in range(len(single)):
        with pytest.raises(MessageError):
            decode_single(single[:n])


@settings(max_examples=150, deadline=None)
@given(msg=any_message, data=st.data())
def test_random_corruption_never_escapes(msg: Any, data: st.DataObject) -> None:
    single = bytearray(encode_single(msg))
    header = bytearray(encode(msg)[0])
    for buf in (single, header):
        edits = data.draw(
            st.lists(
                st.tuples(st.integers(0, len(buf) - 1), st.integers(0, 255)), min_size=1, max_size=4
            )
        )
        for pos, value in edits:
            buf[pos] = value if data.draw(st.booleans()) else buf[pos] ^ (1 << (value % 8))
    ok_decode(lambda: decode_single(bytes(single)))
    ok_decode(lambda: decode([bytes(header), *encode(msg)[1:]]))


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=16),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3)
    ),
    max_leaves=6,
)


@settings(max_examples=150, deadline=None)
@given(msg=any_message, data=st.data())
def test_type_confused_fields_never_escape(msg: Any, data: st.DataObject) -> None:
    header = header_of(msg)
    key = data.draw(st.sampled_from(sorted(header)))
    header[key] = data.draw(msgpack_values)
    ok_decode(lambda: decode(repack(header, *map(bytes, encode(msg)[1:]))))


@settings(max_examples=100, deadline=None)
@given(blob=st.binary(max_size=64))
def test_random_bytes_never_escape(blob: bytes) -> None:
    ok_decode(lambda: decode_single(blob))
    ok_decode(lambda: decode([blob, blob]))


@pytest.mark.parametrize("parts", [[], [1, 2], "abc", b"abc", None, [b"x"] * 4, [object()]])
def test_bad_part_containers(parts: Any) -> None:
    raises_field("parts", lambda: decode(parts))


# ------------------------------------------------------------------ explicit bad cases


def test_nan_corners() -> None:
    corners = np.zeros((1, 8, 3), np.float32)
    corners[0, 3, 1] = np.nan
    raises_field("boxes.corners", lambda: dataclasses.replace(small_boxes(1), corners=corners))
    header = header_of(small_boxes(1))
    header["corners"] = corners.tobytes()
    err = raises_field("boxes.corners", lambda: decode(repack(header)))
    assert "NaN" in str(err)
    inf = np.full((1, 8, 3), np.inf, np.float32)
    raises_field("boxes.corners", lambda: dataclasses.replace(small_boxes(1), corners=inf))


def test_nine_boxes() -> None:
    expected = "boxes.corners: expected shape (K, 8, 3) with K <= 8, got (9, 8, 3)"
    with pytest.raises(MessageError) as info:
        small_boxes(9)
    assert str(info.value) == expected
    header = header_of(small_boxes(8))
    nine = small_boxes(8).corners.tobytes() + bytes(96)
    header.update(corners=nine, part_ids=bytes(9), valid=bytes(9), confidence=bytes(36))
    with pytest.raises(MessageError) as info:
        decode(repack(header))
    assert str(info.value) == expected


def test_box_arrays_must_agree_and_be_in_range() -> None:
    box = small_boxes(2)
    err = raises_field("boxes.valid", lambda: dataclasses.replace(box, valid=np.ones(3, bool)))
    assert "K = 2" in str(err)
    raises_field("boxes.part_ids", lambda: dataclasses.replace(box, part_ids=np.uint8([0, 8])))
    raises_field("boxes.part_ids", lambda: dataclasses.replace(box, part_ids=np.int64([0, 1])))
    conf = np.float32([0.5, 1.5])
    raises_field("boxes.confidence", lambda: dataclasses.replace(box, confidence=conf))
    header = header_of(box)
    header["valid"] = b"\x01\x02"  # a bool byte other than 0/1
    raises_field("boxes.valid", lambda: decode(repack(header)))
    header = header_of(box)
    header["corners"] = header["corners"][:-1]
    raises_field("boxes.corners", lambda: decode(repack(header)))
    raises_field("boxes.corners", lambda: dataclasses.replace(box, corners=[[0.0] * 3] * 8))


def test_empty_box_frame_is_fine() -> None:
    empty = small_boxes(0)
    assert_same(empty, decode(encode(empty)))


def test_quaternion_norm() -> None:
    rot = np.tile(np.float32([1, 0, 0, 0]), (22, 1))
    rot[5] = [1.01, 0, 0, 0]
    err = raises_field(
        "skeleton.rotations", lambda: dataclasses.replace(small_skeleton(), rotations=rot)
    )
    assert "joint 5" in str(err)
    header = header_of(small_skeleton())
    header["rotations"] = rot.tobytes()
    raises_field("skeleton.rotations", lambda: decode(repack(header)))
    rot[5] = [1.0005, 0, 0, 0]  # within 1e-3
    dataclasses.replace(small_skeleton(), rotations=rot)
    raises_field(
        "skeleton.positions",
        lambda: dataclasses.replace(small_skeleton(), positions=np.zeros((21, 3), np.float32)),
    )


def test_text_too_long() -> None:
    err = raises_field("text.text", lambda: TextPrompt(control_id=1, text="x" * 10_000))
    assert "10000" in str(err) and str(MAX_TEXT_CHARS) in str(err)
    TextPrompt(control_id=1, text="x" * MAX_TEXT_CHARS)
    header = header_of(TextPrompt(control_id=1, text="hi"))
    header["text"] = "x" * 10_000
    err = raises_field("text.text", lambda: decode(repack(header)))
    assert "10000" in str(err)


@pytest.mark.parametrize(
    "name", ["../x", "..", ".", ".hidden", "a/b", "a\\b", "", "x" * 129, "a b", "é", "a\x00"]
)
def test_record_name_rejected(name: str) -> None:
    raises_field("rec_start.name", lambda: RecordStart(control_id=1, name=name))
    header = header_of(RecordStart(control_id=1, name="ok"))
    header["name"] = name
    raises_field("rec_start.name", lambda: decode(repack(header)))


@pytest.mark.parametrize("name", ["take_01", "a.b-c", "x" * 128, "_", "2024-01-01T10.00"])
def test_record_name_accepted(name: str) -> None:
    assert decode(encode(RecordStart(control_id=1, name=name))).name == name


def test_envelope_errors() -> None:
    header = header_of(small_boxes())
    raises_field("t", lambda: decode(repack({**header, "t": "nope"})))
    raises_field("t", lambda: decode(repack({**header, "t": 3})))
    err = raises_field("v", lambda: decode(repack({**header, "v": 2})))
    assert "2" in str(err) and str(SCHEMA_VERSION) in str(err)
    raises_field("v", lambda: decode(repack({**header, "v": True})))
    raises_field("v", lambda: decode(repack({k: v for k, v in header.items() if k != "v"})))
    raises_field("header", lambda: decode([msgpack.packb([1, 2, 3])]))
    raises_field("header", lambda: decode([msgpack.packb({1: 2})]))
    raises_field("header", lambda: decode([msgpack.packb({b"v": 1, "t": "reset"})]))
    raises_field("header", lambda: decode([encode(small_boxes())[0] + b"\x00"]))  # trailing


def test_missing_and_extra_fields() -> None:
    header = header_of(small_boxes())
    del header["capture_ns"]
    err = raises_field("boxes.capture_ns", lambda: decode(repack(header)))
    assert "missing" in str(err)
    header = {**header_of(small_boxes()), "bogus": 1}
    err = raises_field("boxes.bogus", lambda: decode(repack(header)))
    assert "unexpected" in str(err)
    header = header_of(small_video())
    del header["depth"]
    raises_field(
        "video.depth", lambda: decode(repack(header, *map(bytes, encode(small_video())[1:])))
    )


def test_wrong_scalar_types() -> None:
    for key, value in [
        ("frame_id", -1),
        ("frame_id", 1.0),
        ("frame_id", True),
        ("capture_ns", 2**63),
        ("stamps", "cam"),
    ]:
        header = {**header_of(small_boxes()), key: value}
        raises_field(f"boxes.{key}", lambda h=header: decode(repack(h)))
    header = {**header_of(small_boxes()), "stamps": [["cam", 1, 2]]}
    raises_field("boxes.stamps[0]", lambda: decode(repack(header)))
    header = {**header_of(small_boxes()), "stamps": [["cam", 1]] * 33}
    raises_field("boxes.stamps", lambda: decode(repack(header)))
    click = header_of(SAMPLES[6])
    for key, value in [
        ("x", math.nan),
        ("x", math.inf),
        ("x", -1.0),
        ("part", 8),
        ("part", -2),
        ("positive", 1),
    ]:
        raises_field(f"click.{key}", lambda h={**click, key: value}: decode(repack(h)))


def test_pixels_wrong_byte_count() -> None:
    parts = [bytes(p) for p in encode(small_video())]
    err = raises_field("video.pixels", lambda: decode([parts[0], parts[1][:-1], parts[2]]))
    assert "60" in str(err) and "59" in str(err)
    raises_field("video.pixels", lambda: decode([parts[0], parts[1] + b"\0", parts[2]]))
    raises_field("video.depth", lambda: decode([parts[0], parts[1], parts[2][:-2]]))
    raises_field("parts", lambda: decode(parts[:2]))
    header = {**header_of(small_video()), "pixel_format": "gray8"}
    raises_field("video.pixels", lambda: decode(repack(header, *parts[1:])))
    header = {**header_of(small_video()), "pixels": 2, "depth": 1}
    raises_field("video.pixels", lambda: decode(repack(header, *parts[1:])))
    header = {**header_of(small_video()), "width": 4097}
    raises_field("video.width", lambda: decode(repack(header, *parts[1:])))
    header = {**header_of(small_video()), "pixel_format": "yuv"}
    raises_field("video.pixel_format", lambda: decode(repack(header, *parts[1:])))
    bad = np.zeros((4, 5, 1), np.uint8)
    err = raises_field("video.pixels", lambda: dataclasses.replace(small_video(), pixels=bad))
    assert "(H, W, 3)" in str(err)


def test_masks_zlib_bomb_and_bad_streams() -> None:
    masks = small_masks()
    h, w = masks.labels.shape
    header = header_of(masks)
    bomb = zlib.compress(bytes(16 << 20), 9)  # 16 MiB of zeros in ~16 KiB
    err = raises_field("masks.labels", lambda: decode(repack({**header, "labels": bomb})))
    assert "more than" in str(err)
    slightly = zlib.compress(bytes(h * w + 1))
    raises_field("masks.labels", lambda: decode(repack({**header, "labels": slightly})))
    short = zlib.compress(bytes(h * w - 1))
    raises_field("masks.labels", lambda: decode(repack({**header, "labels": short})))
    raises_field("masks.labels", lambda: decode(repack({**header, "labels": b"not zlib"})))
    trailing = header["labels"] + b"junk"
    raises_field("masks.labels", lambda: decode(repack({**header, "labels": trailing})))
    nines = zlib.compress(bytes([9]) * (h * w))
    raises_field("masks.labels", lambda: decode(repack({**header, "labels": nines})))
    raises_field("masks.height", lambda: decode(repack({**header, "height": 0})))


def test_oversized_header_rejected() -> None:
    big = msgpack.packb({"v": 1, "t": "text", "pad": bytes(m.MAX_HEADER_BYTES)})
    raises_field("header", lambda: decode([big]))


# ------------------------------------------------------------------ immutability


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda x: type(x).__name__)
def test_immutable(msg: Any) -> None:
    for copy in (msg, decode(encode(msg)), decode([bytearray(p) for p in encode(msg)])):
        for f in dataclasses.fields(copy):
            with pytest.raises(dataclasses.FrozenInstanceError):
                setattr(copy, f.name, getattr(copy, f.name))
        for f in dataclasses.fields(copy):
            value = getattr(copy, f.name)
            if isinstance(value, np.ndarray):
                with pytest.raises(ValueError):
                    value.reshape(-1)[0] = 1


def test_construction_does_not_lock_the_callers_array() -> None:
    pixels = np.zeros((4, 5, 3), np.uint8)
    frame = dataclasses.replace(small_video(), pixels=pixels)
    assert not frame.pixels.flags.writeable and pixels.flags.writeable
    assert np.shares_memory(frame.pixels, pixels)  # no copy: ownership is handed over


# ------------------------------------------------------------------ zero copy


def test_video_decode_is_zero_copy() -> None:
    parts = [bytes(p) for p in encode(small_video())]
    frame = decode(parts)
    assert isinstance(frame, VideoFrame) and frame.depth is not None
    assert np.shares_memory(frame.pixels, np.frombuffer(parts[1], np.uint8))
    assert np.shares_memory(frame.depth, np.frombuffer(parts[2], np.uint8))


def test_video_encode_is_zero_copy() -> None:
    frame = small_video()
    parts = encode(frame)
    assert np.shares_memory(np.frombuffer(parts[1], np.uint8), frame.pixels)
    assert np.shares_memory(np.frombuffer(parts[2], np.uint8), frame.depth)


def test_zmq_frames_decode() -> None:
    zmq = pytest.importorskip("zmq")
    parts = [zmq.Frame(bytes(p)) for p in encode(small_video())]
    assert_same(small_video(), decode(parts))
