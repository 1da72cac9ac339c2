"""Recordings: :func:`rt.recording.read_segment` on segment files made of valid records,
records with fields of the wrong type, lying JPEG / PNG headers and mangled bytes under a
correct CRC, then the file cut, bit-flipped or given a lying length (``recording.segment``).
"""

from __future__ import annotations

import shutil
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
from hypothesis import strategies as st

from bench.fuzz_schemas.common import (
    ACCEPTED,
    ANY_JSON,
    BYTE_OPS,
    POS,
    REJECTED,
    Crash,
    Schema,
    mutate,
    values,
)
from bench.fuzz_schemas.messages import check_message
from bench.fuzz_schemas.valid import VALID, ns, u64
from rt import messages as m
from rt.messages import decode_single, encode_single


def _patched(data: bytes, at: int, value: bytes) -> bytes:
    return data[:at] + value + data[at + len(value):]


def _images() -> dict[str, bytes]:
    """JPEG / PNG payloads for the ``jpeg`` records: valid ones and lying headers."""
    import cv2

    img = (np.arange(16 * 8 * 3, dtype=np.uint16) % 251).astype(np.uint8).reshape(8, 16, 3)
    jpg = cv2.imencode(".jpg", img)[1].tobytes()
    gray = cv2.imencode(".jpg", img[..., 0])[1].tobytes()
    png = cv2.imencode(".png", np.arange(128, dtype=np.uint16).reshape(8, 16) * 300)[1].tobytes()
    sof = jpg.index(b"\xff\xc0") + 5  # height, width follow the precision byte
    dims = lambda w, h: h.to_bytes(2, "big") + w.to_bytes(2, "big")  # noqa: E731
    return {
        "jpeg": jpg, "gray": gray, "png": png,
        "jpeg_bomb": _patched(jpg, sof, dims(30000, 30000)),
        "jpeg_over": _patched(jpg, sof, dims(m.MAX_WIDTH + 1, 8)),
        "jpeg_zero": _patched(jpg, sof, dims(0, 0)),
        "png_bomb": _patched(png, 16, (100000).to_bytes(4, "big") * 2),
        "png_over": _patched(png, 16, (m.MAX_WIDTH + 1).to_bytes(4, "big")),
        "jpeg_cut": jpg[: len(jpg) // 2], "empty": b"", "bmp": b"BM" + b"\x00" * 60,
    }


@dataclass
class SegmentCase:
    records: list[tuple[str, Any]]  # ("ok", payload) | ("bad", payload) | ("raw", bytes)
    file_ops: list[tuple] = field(default_factory=list)
    magic: bytes = b""


@st.composite
def segment_cases(draw: st.DrawFn, images: dict[str, bytes]) -> SegmentCase:
    """A segment of records (valid messages and JPEG frames, and payloads with fields of the
    wrong type, lying image headers, mangled bytes under a correct CRC), then the file cut,
    flipped or given a lying length."""
    from rt.recording import MAX_RECORD_BYTES

    def frame_map(ok: bool) -> dict[str, Any]:
        rec = {"frame_id": draw(u64), "capture_ns": draw(ns), "stamps": [["capture", 5]],
               "gray": False, "jpeg": images["jpeg"], "depth_png": None}
        if draw(st.booleans()):
            rec.update(gray=True, jpeg=images["gray"])
        if draw(st.booleans()):
            rec["depth_png"] = images["png"]
        if not ok:
            key = draw(st.sampled_from(sorted(rec) + ["zz"]))
            rec[key] = draw(ANY_JSON | st.sampled_from(sorted(images.values())))
        return rec

    records: list[tuple[str, Any]] = []
    for _ in range(draw(st.integers(0, 4))):
        how = draw(st.sampled_from(["msg", "jpeg", "fields", "frame", "bytes", "raw"]))
        stream, recv = draw(st.sampled_from(["boxes", "video", "control"])), draw(ns)
        if how == "msg":
            msg = draw(st.one_of(VALID["boxes"], VALID["skeleton"], VALID["click"]))
            records.append(("ok", [stream, "msg", recv, encode_single(msg)]))
        elif how == "jpeg":
            records.append(("ok", [stream, "jpeg", recv, frame_map(True)]))
        elif how == "frame":
            records.append(("bad", [stream, "jpeg", recv, frame_map(False)]))
        elif how == "fields":
            items: list[Any] = [stream, "msg", recv, encode_single(m.Reset(control_id=1))]
            items[draw(st.integers(0, 3))] = draw(values() | st.just("s" * 65))
            records.append(("bad", items if draw(st.booleans()) else {"a": items}))
        elif how == "bytes":
            data = msgpack.packb([stream, "msg", recv, encode_single(m.Reset(control_id=1))])
            records.append(("bad", mutate(data, draw(st.lists(BYTE_OPS, min_size=1,
                                                               max_size=3)))))
        else:
            records.append(("raw", draw(st.binary(max_size=32))))
    ops = draw(st.lists(st.one_of(
        st.tuples(st.just("cut"), POS), st.tuples(st.just("flip"), POS, st.integers(0, 7)),
        st.tuples(st.just("length"), st.sampled_from([0, 1, 2**32 - 1, MAX_RECORD_BYTES,
                                                      MAX_RECORD_BYTES + 1]))), max_size=2))
    magic = draw(st.sampled_from([b"", b""] + [b"DBREC02\n", b"", b"\x00" * 8]))
    return SegmentCase(records, ops, magic)


class RecordingSchema(Schema):
    name = "recording.segment"
    what = "rt.recording.read_segment on corrupted segment files"

    def open(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="dbxf-"))
        self.images = _images()

    def close(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)

    def strategy(self) -> st.SearchStrategy:
        return segment_cases(_images())

    def check(self, case: SegmentCase) -> str:
        from rt.recording import HEADER, MAGIC, ReadReport, RecordingError, read_segment

        blob = bytearray(case.magic or MAGIC)
        for kind, rec in case.records:
            payload = rec if isinstance(rec, bytes) else msgpack.packb(rec, use_bin_type=True)
            if kind == "raw":
                blob += payload
            else:
                blob += HEADER.pack(len(payload), zlib.crc32(payload)) + payload
        for op in case.file_ops:
            if op[0] == "length":
                blob += HEADER.pack(op[1], 0)
            else:
                blob[:] = mutate(bytes(blob), [op])
        path = self.dir / "segment-000001.dbrec"
        path.write_bytes(blob)
        report = ReadReport()
        try:
            got = list(read_segment(path, report))
        except RecordingError:
            return REJECTED
        for r in got:
            if not isinstance(r.stream, str) or not 0 <= r.recv_ns < 2**63:
                raise Crash(f"record with stream {r.stream!r}, recv_ns {r.recv_ns}")
            check_message(r.message)
        if report.records != len(got) or (report.skipped and not report.skip_reasons):
            raise Crash(f"report {report} for {len(got)} records")
        clean = not case.file_ops and not case.magic and all(
            k == "ok" for k, _ in case.records)
        if clean:
            if report.skipped or report.torn or len(got) != len(case.records):
                raise Crash(f"a clean segment read as {report}")
            for r, (_, want) in zip(got, case.records, strict=True):
                if r.stream != want[0] or r.recv_ns != want[2]:
                    raise Crash("a record came back with another stream or time")
                if want[1] == "msg" and r.message != decode_single(want[3]):
                    raise Crash("a message record came back different")
            return ACCEPTED
        return REJECTED if report.skipped or report.torn else ACCEPTED
