"""The dataset build pipeline behind ``dancingbox data build`` (CLI in :mod:`distill.data_build`).

1. **Read + map** (parallel workers): each clip streamed from its archive or folder is parsed
   and its canonical joints placed on the source (:func:`distill.retarget.map_points`).
2. **Per-source correction**: ``"rest"`` maps from each clip's rest pose; ``"motion"`` maps
   from the statistics summed over the source's *train* clips (never val), in path order.
3. **Finish** each clip: retarget, measure the joint-position error, resample to 20 fps,
   face +Z and ground, optionally add the mirror image; then write :mod:`distill.dataset`.

Clip metadata comes from ``MANIFEST.csv`` when the source folder has one; otherwise the source
is the clip's top folder (or archive name), the text is built from the file name the way the
manifest builds it, and val is a stable 10 % of clips by CRC32 of the path. Results do not
depend on the number of workers.
"""

from __future__ import annotations

import csv
import time
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from distill import dataset as ds
from distill.joint_maps import JOINT_MAPS, JointMap, RetargetError, joint_map_for
from distill.normalize import ground_and_face, mirror
from distill.readers import RawClip, ReadError, iter_raw_clips, read_clip
from distill.resample import DATA_FPS, resample
from distill.retarget import (
    correction_from_stats,
    map_points,
    motion_stats,
    rest_correction,
    retarget_points,
)
from models.geometry import matrix_to_quat, quat_to_matrix
from models.skeleton import JOINT_NAMES

_LICENCES = {"bandai_namco": "CC BY-NC 4.0", "reactidle": "MIT", "deepmimic": "MIT"}


def read_manifest(path: str | Path) -> dict[str, dict]:
    """MANIFEST.csv rows by ``path``; needs the columns path, source, license, text, split."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    need = {"path", "source", "license", "text", "split"}
    if rows and not need <= set(rows[0]):
        raise ValueError(f"{path}: manifest lacks columns {sorted(need - set(rows[0]))}")
    return {r["path"]: r for r in rows}


def text_from_name(source: str, stem: str) -> str:
    """The manifest's text template from a file name ("dataset-1_bow_active_001" ->
    "bow, active style", "humanoid3d_dance_a" -> "dance a", "001_acted" -> "standing idle
    (acted)"); other sources: the name with _ and - as spaces."""
    parts = stem.split("_")
    if source.startswith("bandai_namco") and len(parts) >= 3:
        return f"{parts[1].replace('-', ' ')}, {parts[2].replace('-', ' ')} style"
    if source.startswith("deepmimic"):
        return stem.removeprefix("humanoid3d_").replace("_", " ")
    if source.startswith("reactidle") and len(parts) == 2:
        return f"standing idle ({parts[1]})"
    return stem.replace("_", " ").replace("-", " ")


def clip_meta(path: str, row: dict | None, val_percent: float) -> dict:
    """Per-clip metadata from a manifest row or inferred from the path."""
    p = PurePosixPath(path)
    if row is not None:
        return {"path": path, "source": row["source"], "licence": row["license"],
                "text": row["text"], "split": row["split"]}
    source = p.parts[0] if len(p.parts) > 1 else "local"
    licence = next((v for k, v in _LICENCES.items() if source.startswith(k)), "unknown")
    split = "val" if zlib.crc32(path.encode()) % 100 < val_percent else "train"
    return {"path": path, "source": source, "licence": licence,
            "text": text_from_name(source, p.stem), "split": split}


@dataclass
class Mapped:
    """Stage-1 result: meta; q (T, 22, 3) float32 source units; fquat (T, 22, 4) float32 frames;
    times (T,); the map's correction kind and its rest correction or motion statistics."""

    meta: dict
    q: np.ndarray
    fquat: np.ndarray
    times: np.ndarray
    correction: str
    rest_c: np.ndarray | None = None
    stats: tuple[np.ndarray, np.ndarray] | None = None


def map_clip(job: tuple[RawClip, dict, Mapping[str, JointMap]]) -> Mapped | str:
    """Read and map one clip (runs in a worker); an error message instead of raising."""
    raw, meta, maps = job
    try:
        motion = read_clip(raw)
        jmap = joint_map_for(meta["source"], motion.skeleton.names, maps)
        q, f = map_points(motion, jmap, raw.path)
        out = Mapped({**meta, "joint_map": jmap.name, "correction": jmap.correction},
                     q.astype(np.float32),
                     matrix_to_quat(f).astype(np.float32), motion.times, jmap.correction)
        if jmap.correction == "rest":
            out.rest_c = rest_correction(motion, jmap, raw.path)
        else:
            out.stats = motion_stats(q, f)
        return out
    except (ReadError, RetargetError, ValueError) as e:
        return f"{raw.path}: {e}"


def source_corrections(mapped: list[Mapped]) -> dict[str, np.ndarray]:
    """Per-source (22, 3, 3) corrections for ``"motion"`` maps, from train clips in path order."""
    out: dict[str, np.ndarray] = {}
    for src in sorted({m.meta["source"] for m in mapped if m.correction == "motion"}):
        clips = [m for m in mapped if m.meta["source"] == src and m.correction == "motion"]
        train = [m for m in clips if m.meta["split"] == "train"] or clips
        m_sum = sum(m.stats[0] for m in train)
        w_sum = sum(m.stats[1] for m in train)
        out[src] = correction_from_stats(m_sum, w_sum)
    return out


def finish_clip(m: Mapped, correction: np.ndarray, fps: float,
                add_mirror: bool) -> tuple[list[tuple[np.ndarray, np.ndarray, dict]], dict]:
    """Retarget, measure, resample, face, ground (and mirror) one clip.
    Returns [(quat (T', 22, 4) float32, root (T', 3) float32, meta)], error statistics."""
    r = retarget_points(m.q.astype(np.float64), quat_to_matrix(m.fquat), correction, m.times)
    q20, root20 = resample(matrix_to_quat(r.local_rot), r.root, m.times, fps)
    if len(q20) < 2:
        raise ValueError(f"{m.meta['path']}: shorter than two frames at {fps:g} fps")
    loc, root, _ = ground_and_face(quat_to_matrix(q20), root20)
    err_cm = r.err_m * 100.0
    meta = {**m.meta, "fps": fps, "frames": len(q20), "mirrored": False,
            "source_fps": round((len(m.times) - 1) / (m.times[-1] - m.times[0]), 3),
            "scale": round(r.scale, 6),
            "retarget_err_cm": {"mean": round(float(err_cm.mean()), 3),
                                "max": round(float(err_cm.max()), 3)}}
    out = [(matrix_to_quat(loc).astype(np.float32), root.astype(np.float32), meta)]
    if add_mirror:
        ml, mr = mirror(loc, root)
        out.append((matrix_to_quat(ml).astype(np.float32), mr.astype(np.float32),
                    {**meta, "name": meta["name"] + "_mirrored", "mirrored": True}))
    stats = {"sum": err_cm.sum(0), "n": len(err_cm), "max": float(err_cm.max()),
             "swing_sum": float(r.swing_deg.sum()), "swing_n": r.swing_deg.size}
    return out, stats


def _batches(items: Iterable, size: int) -> Iterator[list]:
    batch: list = []
    for it in items:
        batch.append(it)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


class _Progress:
    """A progress bar: tqdm when installed, else a printed line every 10 %."""

    def __init__(self, total: int | None, desc: str, enabled: bool) -> None:
        self.total, self.desc, self.enabled, self.done, self.shown = total, desc, enabled, 0, -10
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, desc=desc, unit="clip", dynamic_ncols=True)
            except ImportError:
                pass

    def update(self, n: int = 1) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.update(n)
        elif self.enabled:
            pct = 100 * self.done // self.total if self.total else self.done
            if pct >= self.shown + 10 or self.done == self.total:
                self.shown = pct
                print(f"{self.desc}: {self.done}/{self.total or '?'} clips", flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def finish_job(job: tuple[Mapped, np.ndarray, float, bool]) -> tuple | str:
    """:func:`finish_clip` for a worker: (meta, clips, stats) or an error message."""
    m, correction, fps, add_mirror = job
    if m.meta["split"] not in ds.SPLITS:
        return f"{m.meta['path']}: unknown split {m.meta['split']!r}"
    try:
        return (m.meta, *finish_clip(m, correction, fps, add_mirror))
    except (ValueError, RetargetError) as e:
        return f"{m.meta['path']}: {e}"


def _run(fn: Callable, jobs: Iterable, pool, bar: _Progress, batch: int) -> Iterator:
    """Results of fn over jobs, in order, in batches (bounded memory), through the pool."""
    try:
        for chunk in _batches(jobs, batch):
            yield from (pool.map(fn, chunk) if pool else map(fn, chunk))
            bar.update(len(chunk))
    finally:
        bar.close()


def build_dataset(source: str | Path, out: str | Path, manifest: str | Path | None = None,
                  add_mirror: bool = False, workers: int = 1, fps: float = DATA_FPS,
                  maps: Mapping[str, JointMap] | None = None, val_percent: float = 10.0,
                  progress: bool = True, log: Callable[[str], None] = print) -> dict:
    """Build the dataset under ``out`` from clips under ``source``; returns the summary."""
    t0 = time.perf_counter()
    maps = dict(JOINT_MAPS if maps is None else maps)
    src = Path(source)
    if manifest is None and src.is_dir() and (src / "MANIFEST.csv").exists():
        manifest = src / "MANIFEST.csv"
    rows = read_manifest(manifest) if manifest else None
    jobs = ((raw, clip_meta(raw.path, rows.get(raw.path) if rows else None, val_percent), maps)
            for raw in iter_raw_clips(src, set(rows) if rows else None))
    mapped: list[Mapped] = []
    errors: list[str] = []
    per_split: dict[str, list] = {s: [] for s in ds.SPLITS}
    err: dict[str, dict] = {}
    pool = None
    if workers > 1:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(workers)
    try:
        bar = _Progress(len(rows) if rows else None, "read+map", progress)
        for r in _run(map_clip, jobs, pool, bar, 8 * workers):
            (errors.append(r) if isinstance(r, str) else mapped.append(r))
        mapped.sort(key=lambda m: (m.meta["source"], m.meta["path"]))
        stems = [PurePosixPath(m.meta["path"]).stem for m in mapped]
        for m, stem in zip(mapped, stems, strict=True):
            m.meta["name"] = stem if stems.count(stem) == 1 else m.meta["path"].rsplit(".", 1)[0]
        corrections = source_corrections(mapped)
        jobs2 = ((m, corrections[m.meta["source"]] if m.correction == "motion" else m.rest_c,
                  fps, add_mirror) for m in mapped)
        bar = _Progress(len(mapped), "retarget", progress)
        for r in _run(finish_job, jobs2, pool, bar, 8 * workers):
            if isinstance(r, str):
                errors.append(r)
                continue
            meta, clips, st = r
            per_split[meta["split"]].extend(clips)
            e = err.setdefault(meta["source"], {"sum": 0.0, "n": 0, "max": 0.0, "swing_sum": 0.0,
                                                "swing_n": 0, "correction": meta["correction"]})
            for k in ("sum", "n", "swing_sum", "swing_n"):
                e[k] = e[k] + st[k]
            e["max"] = max(e["max"], st["max"])
    finally:
        if pool:
            pool.close()
            pool.join()
    missing = sorted(set(rows) - {m.meta["path"] for m in mapped}
                     - {e.split(":", 1)[0] for e in errors}) if rows else []
    summary = summarize(per_split, err, fps, add_mirror)
    summary.update(errors=errors, missing=missing, source=str(src), out=str(out))
    splits = {}
    for split, clips in per_split.items():
        splits[split] = ds.write_split(out, split, [c[0] for c in clips], [c[1] for c in clips],
                                       [c[2] for c in clips])
    summary["build_s"] = round(time.perf_counter() - t0, 2)
    ds.write_info(out, fps, splits, summary)
    for e in errors:
        log(f"skipped {e}")
    if missing:
        log(f"{len(missing)} manifest clips not found under {src} (first: {missing[0]})")
    return summary


def summarize(per_split: dict[str, list], err: dict[str, dict], fps: float,
              add_mirror: bool) -> dict:
    """Counts per source and split, retargeting error per source."""
    table: dict[str, dict] = {}
    for split, clips in per_split.items():
        for _, _, meta in clips:
            row = table.setdefault(meta["source"], {}).setdefault(
                split, {"clips": 0, "mirrored": 0, "frames": 0, "hours": 0.0})
            row["clips"] += 1
            row["mirrored"] += int(meta["mirrored"])
            row["frames"] += meta["frames"]
    for rows in table.values():
        for row in rows.values():
            row["hours"] = round(row["frames"] / fps / 3600.0, 4)
    rt = {}
    for src, e in sorted(err.items()):
        per_joint = e["sum"] / max(e["n"], 1)
        rt[src] = {"mean": round(float(per_joint.mean()), 3), "max": round(e["max"], 3),
                   "per_joint_mean": dict(zip(JOINT_NAMES, np.round(per_joint, 2).tolist(),
                                              strict=True)),
                   "swing_fix_deg_mean": round(e["swing_sum"] / max(e["swing_n"], 1), 3),
                   "correction": e["correction"]}
    return {"fps": fps, "mirror": add_mirror, "table": table,
            "hours": {s: {k: v["hours"] for k, v in rows.items()} for s, rows in table.items()},
            "retarget_err_cm": rt}


def format_table(summary: dict) -> str:
    """The summary as a text table (one row per source and split, then totals)."""
    head = (f"{'source':<16}{'split':<7}{'clips':>7}{'mirror':>8}{'frames':>10}{'hours':>9}"
            f"{'err mean cm':>13}{'err max cm':>12}")
    lines = [head, "-" * len(head)]
    tot = {"clips": 0, "mirrored": 0, "frames": 0, "hours": 0.0}
    for src in sorted(summary["table"]):
        e = summary["retarget_err_cm"].get(src, {})
        for split in ds.SPLITS:
            row = summary["table"][src].get(split)
            if not row:
                continue
            lines.append(f"{src:<16}{split:<7}{row['clips']:>7}{row['mirrored']:>8}"
                         f"{row['frames']:>10}{row['hours']:>9.3f}"
                         f"{e.get('mean', float('nan')):>13.2f}{e.get('max', float('nan')):>12.2f}")
            for k in tot:
                tot[k] += row[k]
    lines.append("-" * len(head))
    lines.append(f"{'total':<23}{tot['clips']:>7}{tot['mirrored']:>8}{tot['frames']:>10}"
                 f"{tot['hours']:>9.3f}")
    return "\n".join(lines)
