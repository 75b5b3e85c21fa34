"""The training dataset cache: every mocap take converted once to virtual IMUs + labels, reused by training and
evaluation (built by ``pip-build-cache``, :mod:`pip_kinematics.tools.build_cache`).

Format (version 1)
------------------
A directory::

    <cache>/index.json                 the index (below)
    <cache>/<source>/<stem>.npz        one archive per take, e.g. cmu_bvh/07_10.npz, cmu_amc/14_27.npz

``index.json`` (UTF-8 JSON object):

* ``format`` = ``"pip_ros2.dataset_cache"``, ``version`` = 1, ``created`` (ISO 8601 UTC);
* ``skeleton_height_m`` (every take is retargeted to ``Skeleton(height_m)``), ``fps`` (60.0);
* ``synthesis``: ``acc_n`` (4), ``contact_threshold_m`` (0.008 per 60 Hz frame), ``imu_joints``,
  ``imu_mount_offsets`` (6 x 3, m, bone frames);
* ``arrays``: for each array name its per-frame shape (the full shape is (frames, ...)), all ``float32``;
* ``data_root``: absolute path of the source data when built (a list for several folders, e.g. ``mocap`` and
  ``mocap_extra``); ``code_digest``: hash of the reader, skeleton and
  synthesis code that made the arrays (an archive is reused only by the same code, same source size and mtime);
* ``takes``: list of ``{id, name, source, file, asf, description, activity, split, frames, seconds, npz,
  source_bytes, source_mtime_ns}``: ``id`` = ``"<source>/<stem>"``; ``file``/``asf`` relative to ``data_root``;
  ``activity`` a class in ``ACTIVITY_CLASSES``; ``split`` "train" or "test"; ``npz`` relative to the cache;
  augmented copies add ``augmentation`` ("mirror": ``mirror_of``; "hold": ``augmented_from`` and ``hold``, the
  draw of :func:`synthesis.hold_variant`; "warp": ``augmented_from`` and ``speed``; "body": ``augmented_from``
  and ``body``, the draw of :func:`body_variants.draw_body`); ``mirror_train`` / ``holds_train`` /
  ``warp_train`` / ``bodies_train`` say which copies the cache holds;
* ``failed``: list of ``{file, error}`` for takes that could not be converted (reported, not fatal).

Each ``.npz`` is written with :func:`numpy.savez` (uncompressed, no pickles; read with ``allow_pickle=False``) and
holds exactly these float32 arrays, N = frames, world = REP 103 (x forward, y left, z up, m, s), 60 Hz:

=====================  ===============  ============================================================================
``orientation``        (N, 6, 3, 3)     virtual IMU bone orientations R_MB, sites in IMU_SITES order (root last)
``free_acceleration``  (N, 6, 3)        world free acceleration of the mount points, gravity removed, m/s^2 (n = 4)
``local_rot``          (N, 24, 3, 3)    local joint rotations (root: relative to world), SMPL joint order
``root_translation``   (N, 3)           world pelvis position, m (floor z = 0)
``leaf_pos``           (N, 5, 3)        LEAF_JOINTS positions, root-relative, in the root frame, m
``full_pos``           (N, 23, 3)       joints 1..23, root-relative, in the root frame, m
``reduced_6d``         (N, 15, 6)       6D of R_root^T R_global(j), j in REDUCED_JOINTS
``velocity``           (N, 24, 3)       joint velocities in the root frame, m/s (not divided by vel_scale)
``contact``            (N, 2)           foot contact labels (left, right), 1.0 = contact
=====================  ===============  ============================================================================

The formulas are those of :mod:`pip_kinematics.core.data.synthesis`. No noise is baked in: training adds its own.

Split: the ``split`` column of ``MANIFEST_extra.tsv`` where a take is listed, else the README's test list
(``README_TEST_TAKES``), else train. Activity classes: the README's classes for test takes; for the others a
keyword rule on the manifest description (``activity_class``), or a table for the ``cmu_bvh`` takes
(``CMU_BVH_CLASSES``, from the CMU index; best effort, used for reporting counts only).
"""
from __future__ import annotations

import datetime as _dt
import fnmatch
import json
import os
import tempfile
import zipfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from pip_kinematics.core.data.motion import FPS, MotionSequence
from pip_kinematics.core.body.skeleton import IMU_JOINTS, Skeleton
from pip_kinematics.core.data.body_variants import draw_body, sex_proportions
from pip_kinematics.core.data.synthesis import (ACC_SMOOTHING_N, CONTACT_THRESHOLD_M, draw_time_warp, hold_variant,
                                                make_labels, mirror, synthesize_imu, time_warp, with_body)

__all__ = [
    "CACHE_FORMAT", "CACHE_VERSION", "ARRAY_SHAPES", "ACTIVITY_CLASSES", "README_TEST_TAKES", "CacheError",
    "TakeSource", "CachedTake", "BuildReport", "data_roots", "discover_takes", "activity_class", "take_arrays",
    "write_take", "read_take", "augmentation_kind", "read_index", "code_digest", "build_cache", "load_cache", "summarize", "format_summary",
]

CACHE_FORMAT = "pip_ros2.dataset_cache"
CACHE_VERSION = 1
INDEX_NAME = "index.json"
MIRROR_SUFFIX = "~mirror"  # id/name suffix of a mirrored train take (build_cache(mirror_train=True))
HOLD_SUFFIX = "~hold"  # id/name suffix of a train take with a still hold (build_cache(holds_train=True))
WARP_SUFFIX = "~warp"  # id/name suffix of a time-warped train take (build_cache(warp_train=True))
BODY_SUFFIX = "~body"  # id/name suffix of a train take on another body (build_cache(bodies_train=True))
MANIFEST_NAME = "MANIFEST_extra.tsv"
MIN_FRAMES = 13  # PIP discards sequences of <= 12 frames
#: Share of the train takes that get a still-hold copy (``holds_train``), chosen per take id.
HOLD_FRACTION = 0.35
#: Shares of the train takes that get a time-warped copy (``warp_train``) / a copy on another body
#: (``bodies_train``), chosen per take id.
WARP_FRACTION = 0.5
BODY_FRACTION = 0.5

#: Per-frame shape of each array of a take archive (all float32).
ARRAY_SHAPES: dict[str, tuple[int, ...]] = {
    "orientation": (6, 3, 3), "free_acceleration": (6, 3), "local_rot": (24, 3, 3), "root_translation": (3,),
    "leaf_pos": (5, 3), "full_pos": (23, 3), "reduced_6d": (15, 6), "velocity": (24, 3), "contact": (2,),
}

ACTIVITY_CLASSES = (
    "walk", "run", "jump", "turn", "sit_stand", "stairs", "playground", "dance", "exercise", "other",
)

#: The README's test takes with their classes, by (source folder, stem).
README_TEST_TAKES: dict[tuple[str, str], str] = {
    **{("cmu_bvh", s): "walk" for s in ("07_09", "07_10", "07_11", "02_01")},
    ("cmu_amc", "35_05"): "walk", ("cmu_amc", "39_03"): "walk",
    ("cmu_amc", "13_31"): "exercise",
    ("cmu_bvh", "09_08"): "run", ("cmu_bvh", "09_09"): "run", ("cmu_amc", "127_12"): "run",
    ("cmu_bvh", "13_39"): "jump", ("cmu_bvh", "13_40"): "jump",
    ("cmu_amc", "16_17"): "turn", ("cmu_amc", "16_19"): "turn", ("cmu_bvh_31joint", "06_11"): "turn",
    ("cmu_amc", "14_27"): "sit_stand", ("cmu_amc", "14_21"): "stairs", ("cmu_bvh_31joint", "01_07"): "playground",
    **{("cmu_bvh", s): "dance" for s in ("dance_salsa_10", "dance_martial_09", "dance_indian_14")},
}

#: Classes of the cmu_bvh takes (not in the manifest), by CMU subject or by stem (stem wins). Best effort.
CMU_BVH_CLASSES: dict[str, str] = {
    "02": "walk", "02_03": "run", "02_04": "jump", "03": "walk", "05": "walk", "06": "walk", "07": "walk",
    "09": "run", "10": "walk", "12": "walk", "13": "jump", "14": "other",
}

# keyword rules on a manifest description, first match wins
_RULES: tuple[tuple[tuple[str, ...], str], ...] = (
    (("dance",), "dance"), (("playground",), "playground"), (("sit ", "sit,", "stand up"), "sit_stand"),
    (("steps", "stair"), "stairs"),
    (("exercise", "jumping jacks", "squat", "side twist", "stretch", "bend over"), "exercise"), (("turn",), "turn"),
    (("jump", "hop", "leap"), "jump"), (("run", "jog"), "run"), (("walk",), "walk"),
)


class CacheError(ValueError):
    """A cache directory, index or take archive is missing, malformed or inconsistent (message names the file)."""


def activity_class(source: str, stem: str, description: str = "") -> str:
    """Activity class of a take for per-class counts and metrics (see the module docstring)."""
    if (source, stem) in README_TEST_TAKES:
        return README_TEST_TAKES[(source, stem)]
    text = description.lower()
    if text:
        for words, cls in _RULES:
            if any(w in text + " " for w in words):
                return cls
        return "other"
    if stem.startswith("dance"):
        return "dance"
    if source == "cmu_bvh":
        return CMU_BVH_CLASSES.get(stem, CMU_BVH_CLASSES.get(stem.split("_")[0], "other"))
    return "other"


# --- discovery ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TakeSource:
    """One source take: ``path`` (absolute), ``rel`` (relative to the data root, posix), ``source`` (top folder),
    ``stem``, ``asf`` (absolute path of the ASF skeleton for AMC, else None), ``description``, ``activity``,
    ``split``."""

    path: str
    rel: str
    source: str
    stem: str
    asf: str | None
    description: str
    activity: str
    split: str

    @property
    def id(self) -> str:
        return f"{self.source}/{self.stem}"


def _stem(name: str) -> str:
    for ext in (".bvh.gz", ".amc.gz", ".bvh", ".amc"):
        if name.lower().endswith(ext):
            return name[: -len(ext)]
    return name


def _read_manifest(root: Path) -> dict[str, tuple[str, str]]:
    """rel path -> (description, split) from MANIFEST_extra.tsv (empty if absent)."""
    path = root / MANIFEST_NAME
    out: dict[str, tuple[str, str]] = {}
    if not path.is_file():
        return out
    lines = path.read_text(encoding="utf-8").splitlines()
    header = lines[0].split("\t") if lines else []
    try:
        i_path, i_act, i_split = header.index("path"), header.index("activity"), header.index("split")
    except ValueError:
        raise CacheError(f"{path}: header must have path, activity and split columns, got {header}") from None
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cols = line.split("\t")
        if len(cols) <= max(i_path, i_act, i_split):
            raise CacheError(f"{path}:{n}: expected {len(header)} tab-separated columns")
        split = cols[i_split].strip()
        if split not in ("train", "test"):
            raise CacheError(f"{path}:{n}: split must be train or test, got {split!r}")
        out[cols[i_path].strip()] = (cols[i_act].strip(), split)
    return out


def find_asf(amc: Path, stem: str) -> Path | None:
    """The ASF skeleton of an AMC take: the one ASF beside it, else the one named after the subject (14_27 -> 14)."""
    cands = sorted(p for p in amc.parent.iterdir() if p.name.lower().endswith((".asf", ".asf.gz")))
    if len(cands) == 1:
        return cands[0]
    subject = stem.split("_")[0]
    for p in cands:
        if p.name.split(".")[0] == subject:
            return p
    return None


def data_roots(data_root) -> list[Path]:
    """The data folder(s) of ``data_root``: one path, or a sequence of paths (e.g. ``mocap`` and ``mocap_extra``)."""
    roots = [data_root] if isinstance(data_root, (str, os.PathLike)) else list(data_root)
    if not roots:
        raise CacheError("no data root given")
    return [Path(r).resolve() for r in roots]


def discover_takes(data_root) -> list[TakeSource]:
    """Every BVH/AMC take (plain or .gz) under ``data_root`` (one folder or several, :func:`data_roots`), sorted
    by folder then path, with its split and activity class. Two folders holding the same take id is an error."""
    takes: list[TakeSource] = []
    seen: dict[str, str] = {}
    for root in data_roots(data_root):
        for t in _discover_one(root):
            if t.id in seen:
                raise CacheError(f"take {t.id} is in two data roots: {seen[t.id]} and {t.path}")
            seen[t.id] = t.path
            takes.append(t)
    return takes


def _discover_one(root: Path) -> list[TakeSource]:
    if not root.is_dir():
        raise CacheError(f"{root}: data root is not a directory")
    manifest = _read_manifest(root)
    takes = []
    for p in sorted(root.rglob("*")):
        name = p.name.lower()
        if not p.is_file() or not name.endswith((".bvh", ".bvh.gz", ".amc", ".amc.gz")):
            continue
        rel = p.relative_to(root).as_posix()
        source = rel.split("/")[0] if "/" in rel else "."
        stem = _stem(p.name)
        asf = None
        if ".amc" in name:
            found = find_asf(p, stem)
            asf = str(found) if found is not None else None
        description, split = manifest.get(rel, ("", ""))
        if not split:
            split = "test" if (source, stem) in README_TEST_TAKES else "train"
        takes.append(TakeSource(str(p), rel, source, stem, asf, description,
                                activity_class(source, stem, description), split))
    return takes


# --- one take ---------------------------------------------------------------------------------------

def augmentation_kind(entry: dict) -> str:
    """The kind of copy an index entry is ("mirror", "hold", "warp", "body"), "" for an original take (entries of
    caches older than the ``augmentation`` field mark mirrors by ``mirror_of`` only)."""
    return entry.get("augmentation") or ("mirror" if entry.get("mirror_of") else "")


def take_arrays(seq: MotionSequence, imu_from: MotionSequence | None = None) -> dict[str, np.ndarray]:
    """The float32 arrays of one take archive (ARRAY_SHAPES) from a motion sequence; ``imu_from``: the virtual
    IMUs from that sequence instead (the same motion on another body, :func:`synthesis.with_body`)."""
    imu = synthesize_imu(seq if imu_from is None else imu_from)
    lab = make_labels(seq)
    arrays = {
        "orientation": imu.orientation, "free_acceleration": imu.free_acceleration,
        "local_rot": seq.local_rot, "root_translation": seq.root_translation,
        "leaf_pos": lab.leaf_pos, "full_pos": lab.full_pos, "reduced_6d": lab.reduced_6d,
        "velocity": lab.velocity, "contact": lab.contact,
    }
    return {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in arrays.items()}


def _atomic_write(path: Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_take(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    """Write one take archive atomically (validated against ARRAY_SHAPES first)."""
    _validate_arrays(str(path), arrays, None)
    _atomic_write(Path(path), lambda f: np.savez(f, **{k: arrays[k] for k in ARRAY_SHAPES}))


def _validate_arrays(where: str, arrays: dict[str, np.ndarray], frames: int | None) -> int:
    missing = [k for k in ARRAY_SHAPES if k not in arrays]
    if missing:
        raise CacheError(f"{where}: missing arrays {missing}")
    if frames is not None:
        n = int(frames)
    else:
        n = int(np.shape(arrays["orientation"])[0]) if np.ndim(arrays["orientation"]) else -1
    for k, tail in ARRAY_SHAPES.items():
        a = arrays[k]
        if a.dtype != np.float32:
            raise CacheError(f"{where}: array {k!r} has dtype {a.dtype}, expected float32")
        if a.shape != (n,) + tail:
            raise CacheError(f"{where}: array {k!r} has shape {a.shape}, expected {(n,) + tail}")
        if not np.all(np.isfinite(a)):
            raise CacheError(f"{where}: array {k!r} has non-finite values")
    return n


def read_take(path: str | os.PathLike, *, frames: int | None = None) -> dict[str, np.ndarray]:
    """Load and validate one take archive (no pickles). Raises :class:`CacheError` naming the file and problem."""
    path = str(path)
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise CacheError(f"{path}: not an .npz archive (a bare .npy array)")
        with z:
            missing = [k for k in ARRAY_SHAPES if k not in z.files]
            if missing:
                raise CacheError(f"{path}: not a take archive: missing arrays {missing}")
            arrays = {k: z[k] for k in ARRAY_SHAPES}
    except CacheError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise CacheError(f"{path}: not a readable take archive ({type(exc).__name__}: {exc})") from None
    _validate_arrays(path, arrays, frames)
    return arrays


# --- index, reading ----------------------------------------------------------------------------------

def code_digest() -> str:
    """sha256 (16 hex) of the code that determines the arrays: the readers and the IMU synthesis (``data/*.py``
    but this file), ``body/skeleton.py`` and ``body/rotations.py``. A cache built by other code is rebuilt rather
    than reused."""
    import hashlib

    core = Path(__file__).resolve().parents[1]
    files = sorted(p for p in (core / "data").glob("*.py") if p.name != "cache.py") + \
        [core / "body" / n for n in ("skeleton.py", "rotations.py")]
    h = hashlib.sha256()
    for f in files:
        if f.is_file():
            h.update(f.relative_to(core).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _synthesis_params(height_m: float) -> dict[str, Any]:
    return {
        "acc_n": ACC_SMOOTHING_N, "contact_threshold_m": CONTACT_THRESHOLD_M, "imu_joints": list(IMU_JOINTS),
        "imu_mount_offsets": np.round(Skeleton(height_m).imu_mount_offsets, 9).tolist(),
    }


def read_index(cache_dir: str | os.PathLike) -> dict[str, Any]:
    """The parsed and checked ``index.json`` of a cache directory."""
    path = Path(cache_dir) / INDEX_NAME
    if not path.is_file():
        raise CacheError(f"{path}: no cache index here (build one with pip-build-cache)")
    try:
        index = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CacheError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(index, dict) or index.get("format") != CACHE_FORMAT:
        raise CacheError(f"{path}: not a {CACHE_FORMAT} index")
    if index.get("version") != CACHE_VERSION:
        raise CacheError(f"{path}: cache version {index.get('version')} != {CACHE_VERSION}: rebuild it")
    for key in ("skeleton_height_m", "fps", "takes"):
        if key not in index:
            raise CacheError(f"{path}: missing field {key!r}")
    for i, t in enumerate(index["takes"]):
        for key in ("id", "name", "npz", "split", "frames", "activity"):
            if key not in t:
                raise CacheError(f"{path}: takes[{i}] lacks field {key!r}")
    return index


@dataclass(frozen=True, eq=False)
class CachedTake:
    """One cached take: its index ``entry`` (dict), ``arrays`` (ARRAY_SHAPES, float32) and the cache's
    ``height_m`` and ``fps``. ``take["orientation"]`` etc. index the arrays."""

    entry: dict[str, Any]
    arrays: dict[str, np.ndarray]
    height_m: float
    fps: float

    @property
    def name(self) -> str:
        return self.entry["name"]

    @property
    def id(self) -> str:
        return self.entry["id"]

    @property
    def split(self) -> str:
        return self.entry["split"]

    @property
    def activity(self) -> str:
        return self.entry["activity"]

    @property
    def num_frames(self) -> int:
        return int(self.entry["frames"])

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def motion(self) -> MotionSequence:
        """The ground-truth motion (float64) on the cache's skeleton."""
        return MotionSequence(self.name, self.arrays["local_rot"], self.arrays["root_translation"],
                              Skeleton(self.height_m), self.fps, self.entry.get("source", ""), self.activity)


def load_cache(cache_dir: str | os.PathLike, split: str | Iterable[str] | None = "train", *,
               activity: str | Iterable[str] | None = None, ids: Iterable[str] | None = None) -> list[CachedTake]:
    """Takes of a cache (index order), filtered by ``split`` ("train", "test", several, or None = all),
    ``activity`` class(es) and ``ids``. Every archive is validated; a bad one raises :class:`CacheError`."""
    index = read_index(cache_dir)
    splits = None if split is None else {split} if isinstance(split, str) else set(split)
    acts = None if activity is None else {activity} if isinstance(activity, str) else set(activity)
    wanted = None if ids is None else set(ids)
    out = []
    for t in index["takes"]:
        if (splits is not None and t["split"] not in splits) or (acts is not None and t["activity"] not in acts):
            continue
        if wanted is not None and t["id"] not in wanted:
            continue
        arrays = read_take(Path(cache_dir) / t["npz"], frames=int(t["frames"]))
        out.append(CachedTake(dict(t), arrays, float(index["skeleton_height_m"]), float(index["fps"])))
    return out


# --- building ----------------------------------------------------------------------------------------

def _default_loader(path: str, asf: str | None, height_m: float) -> MotionSequence:
    from pip_kinematics.core.data import load_motion  # the readers (bvh.py, asf_amc.py, retarget.py)

    return load_motion(path, asf=asf, height_m=height_m)


#: Boundary frames whose virtual-IMU free acceleration exceeds this (m/s^2, ~10 g) are mocap glitches (a pose jump
#: between the first/last frames of some CMU takes, e.g. 16_15, 05_14), not motion: they are trimmed.
GLITCH_ACCELERATION = 100.0
GLITCH_SEARCH_FRAMES = 12


def trim_boundary_glitches(seq: MotionSequence, max_passes: int = 4) -> MotionSequence:
    """Drop leading/trailing frames (searching ``GLITCH_SEARCH_FRAMES`` at each end) that hold a pose jump.

    A frame counts as a glitch when its synthesized IMU free acceleration exceeds ``GLITCH_ACCELERATION``; the
    take is cut ``ACC_SMOOTHING_N`` frames past the last such frame near each end, and the check is repeated on
    the trimmed take (its boundary accelerations are recomputed) up to ``max_passes`` times."""
    for _ in range(max_passes):
        acc = np.linalg.norm(synthesize_imu(seq).free_acceleration, axis=-1).max(axis=1)
        bad = np.flatnonzero(acc > GLITCH_ACCELERATION)
        n = seq.num_frames
        head = bad[bad < GLITCH_SEARCH_FRAMES]
        tail = bad[bad >= n - GLITCH_SEARCH_FRAMES]
        start = int(head.max()) + ACC_SMOOTHING_N + 1 if head.size else 0
        stop = int(tail.min()) - ACC_SMOOTHING_N if tail.size else n
        if (start == 0 and stop == n) or stop - start < MIN_FRAMES:
            return seq
        seq = seq.slice(start, stop)
    return seq


def _augmented_copies(take: TakeSource, seq: MotionSequence, augment: frozenset[str]
                      ) -> list[tuple[str, dict, dict[str, np.ndarray]]]:
    """The augmented TRAIN copies of one take: (suffix, index fields, arrays) per kind of ``augment`` that draws
    this take (each kind from its own generator seeded by the take id, so adding a kind changes no other copy)."""
    def rng(kind: str) -> np.random.Generator:
        return np.random.default_rng(list(take.id.encode()) + ([] if kind == "hold" else list(kind.encode())))

    out = []
    if "hold" in augment:
        r = rng("hold")
        if r.random() < HOLD_FRACTION:  # a still T-pose / stand held into or out of the take
            held, how = hold_variant(seq, r)
            out.append((HOLD_SUFFIX, {"augmentation": "hold", "hold": how}, take_arrays(held)))
    if "warp" in augment:
        r = rng("warp")
        if r.random() < WARP_FRACTION:
            speed = draw_time_warp(r)
            warped = time_warp(seq, speed)
            if warped.num_frames >= MIN_FRAMES:
                out.append((WARP_SUFFIX, {"augmentation": "warp", "speed": speed}, take_arrays(warped)))
    if "body" in augment:
        r = rng("body")
        if r.random() < BODY_FRACTION:
            skeleton, how = draw_body(r, sex_proportions())
            out.append((BODY_SUFFIX, {"augmentation": "body", "body": how},
                        take_arrays(seq, imu_from=with_body(seq, skeleton))))
    if "mirror" in augment:  # left/right mirrored copy of every train take
        out.append((MIRROR_SUFFIX, {"augmentation": "mirror"}, take_arrays(mirror(seq))))
    return out


def _build_one(job: tuple[TakeSource, str, float, Callable | None, frozenset]) -> tuple[list[dict], str | None]:
    take, out_dir, height_m, loader, augment = job
    try:
        if take.rel.lower().endswith((".amc", ".amc.gz")) and take.asf is None:
            raise CacheError("no ASF skeleton file next to it")
        seq = trim_boundary_glitches((loader or _default_loader)(take.path, take.asf, height_m))
        if abs(seq.fps - FPS) > 1e-6:
            raise CacheError(f"reader returned {seq.fps} Hz, the cache is {FPS} Hz")
        if seq.num_frames < MIN_FRAMES:
            raise CacheError(f"too short: {seq.num_frames} frames (< {MIN_FRAMES})")
        npz = f"{take.source}/{take.stem}.npz"
        write_take(Path(out_dir) / npz, take_arrays(seq))
        st = os.stat(take.path)
        root = Path(take.path[: len(take.path) - len(take.rel)])
        entry = {
            "id": take.id, "name": take.stem, "source": take.source, "file": take.rel,
            "asf": None if take.asf is None else Path(take.asf).relative_to(root).as_posix(),
            "description": take.description, "activity": take.activity, "split": take.split,
            "frames": seq.num_frames, "seconds": round(seq.num_frames / FPS, 4), "npz": npz,
            "source_bytes": st.st_size, "source_mtime_ns": st.st_mtime_ns,
        }
        entries = [entry]
        for suffix, fields, arrays in (_augmented_copies(take, seq, augment) if take.split == "train" else []):
            npz_c = f"{take.source}/{take.stem}{suffix}.npz"
            write_take(Path(out_dir) / npz_c, arrays)
            frames = int(arrays["orientation"].shape[0])
            link = {"mirror_of": take.id} if fields["augmentation"] == "mirror" else {"augmented_from": take.id}
            entries.append(dict(entry, id=take.id + suffix, name=take.stem + suffix, npz=npz_c, frames=frames,
                                seconds=round(frames / FPS, 4), **fields, **link))
        return entries, None
    except Exception as exc:  # per-take failure: reported and counted, never fatal
        return [], f"{type(exc).__name__}: {exc}".splitlines()[0]


@dataclass(frozen=True)
class BuildReport:
    """What :func:`build_cache` did: ``index`` (as written), ids ``built`` and ``reused``, ``failed`` (file, error)."""

    index: dict[str, Any]
    built: tuple[str, ...]
    reused: tuple[str, ...]
    failed: tuple[tuple[str, str], ...]


def build_cache(data_root, out_dir: str | os.PathLike, *,
                split: str | Iterable[str] = ("train", "test"), jobs: int = 1, height_m: float = 1.75,
                force: bool = False, only: str | None = None, loader: Callable | None = None,
                progress: bool = True, mirror_train: bool = False, holds_train: bool = False,
                warp_train: bool = False, bodies_train: bool = False) -> BuildReport:
    """Convert every take of ``data_root`` in ``split`` into ``out_dir`` (format in the module docstring).

    Up-to-date archives of an existing compatible cache are reused unless ``force`` (same parameters and
    ``code_digest``, same source size and mtime); entries of splits not selected are kept (also with ``force``).
    ``only`` is a glob on the relative source path (e.g. ``"cmu_bvh/07_*"``).
    ``loader(path, asf, height_m) -> MotionSequence`` defaults to :func:`pip_kinematics.core.data.load_motion`
    (it must be picklable when ``jobs > 1``). A take that fails is listed in ``failed`` and the build goes on.
    ``mirror_train`` adds a left/right mirrored copy of every TRAIN take (id ``<id>~mirror``, ``mirror_of`` in its
    index entry): augmentation that doubles the training data; test takes are never mirrored. ``holds_train``
    adds, for a seeded ``HOLD_FRACTION`` of the train takes, a copy with a still T-pose or straight stand held into
    or out of the take (id ``<id>~hold``, :func:`synthesis.hold_variant`, ``hold`` in its index entry says how).
    ``warp_train``: for a seeded ``WARP_FRACTION``, a copy played faster or slower (``<id>~warp``,
    :func:`synthesis.time_warp`, ``speed`` in its entry); ``bodies_train``: for a seeded ``BODY_FRACTION``, a copy
    whose IMUs come from another body (``<id>~body``, :mod:`body_variants`, ``body`` in its entry).
    ``data_root`` is one folder or several (:func:`data_roots`).
    """
    from tqdm import tqdm

    Skeleton(height_m)  # validates the height
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    splits = {split} if isinstance(split, str) else set(split)
    if not splits <= {"train", "test"}:
        raise ValueError(f"split must be train and/or test, got {sorted(splits)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    takes = [t for t in discover_takes(data_root)
             if t.split in splits and (only is None or fnmatch.fnmatch(t.rel, only))]
    params = {"version": CACHE_VERSION, "skeleton_height_m": float(height_m), "fps": FPS,
              "synthesis": _synthesis_params(height_m), "code_digest": code_digest(),
              "mirror_train": bool(mirror_train), "holds_train": bool(holds_train),
              "warp_train": bool(warp_train), "bodies_train": bool(bodies_train)}
    augment = frozenset(k for k, on in (("mirror", mirror_train), ("hold", holds_train), ("warp", warp_train),
                                        ("body", bodies_train)) if on)

    old: dict[str, dict] = {}
    if (out / INDEX_NAME).is_file():
        try:
            prev = read_index(out)
            if all(prev.get(k) == v for k, v in params.items()):
                old = {t["id"]: t for t in prev["takes"] if (out / t["npz"]).is_file()}
        except CacheError:
            old = {}

    entries: dict[str, dict] = {}
    reused, todo = [], []
    for t in takes:
        e = old.get(t.id)
        st = os.stat(t.path)
        fresh = e is not None and e.get("source_bytes") == st.st_size and e.get("source_mtime_ns") == st.st_mtime_ns
        mirrored = old.get(t.id + MIRROR_SUFFIX)
        if mirror_train and t.split == "train" and mirrored is None:
            fresh = False
        if fresh and not force and e.get("split") == t.split:
            entries[t.id] = dict(e, activity=t.activity, description=t.description)
            for extra in (old.get(t.id + HOLD_SUFFIX), old.get(t.id + WARP_SUFFIX), old.get(t.id + BODY_SUFFIX),
                          mirrored if mirror_train else None):
                if extra is not None and t.split == "train":
                    entries[extra["id"]] = dict(extra, activity=t.activity, description=t.description)
            reused.append(t.id)
        else:
            todo.append(t)
    selected_ids = {t.id for t in takes}
    for tid, e in old.items():  # keep the other splits' takes of a compatible cache
        if e["split"] not in splits and tid not in selected_ids:
            entries[tid] = e

    built, failed = [], []
    jobs_args = [(t, str(out), float(height_m), loader, augment) for t in todo]
    bar = tqdm(total=len(todo), desc="pip-build-cache", unit="take", disable=not progress or not todo)
    if jobs == 1 or len(todo) <= 1:
        results: Iterable = ((t, _build_one(a)) for t, a in zip(todo, jobs_args))
        pool = None
    else:
        pool = ProcessPoolExecutor(max_workers=jobs)
        results = zip(todo, pool.map(_build_one, jobs_args))
    try:
        for t, (new_entries, error) in results:
            if new_entries:
                entries.update({e["id"]: e for e in new_entries})
                built.append(t.id)
            else:
                failed.append((t.rel, error))
                bar.write(f"pip-build-cache: FAILED {t.rel}: {error}")
            bar.update(1)
            bar.set_postfix(failed=len(failed))
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown()

    index = {
        "format": CACHE_FORMAT, **params,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "data_root": [str(r) for r in data_roots(data_root)] if len(data_roots(data_root)) > 1
        else str(data_roots(data_root)[0]),
        "arrays": {k: list(v) for k, v in ARRAY_SHAPES.items()}, "dtype": "float32",
        "takes": sorted(entries.values(), key=lambda e: e["id"]),
        "failed": [{"file": f, "error": e} for f, e in failed],
    }
    _atomic_write(out / INDEX_NAME, lambda f: f.write(json.dumps(index, indent=1) + "\n"), mode="w")
    return BuildReport(index, tuple(built), tuple(reused), tuple(failed))


# --- reporting -------------------------------------------------------------------------------------------

def summarize(takes: Iterable[dict]) -> dict[str, dict[str, dict[str, float]]]:
    """Counts per split: ``{split: {"all" | activity: {"takes", "frames", "minutes"}}}`` from index entries."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for t in takes:
        for key in ("all", t["activity"]):
            c = out.setdefault(t["split"], {}).setdefault(key, {"takes": 0, "frames": 0, "minutes": 0.0})
            c["takes"] += 1
            c["frames"] += int(t["frames"])
            c["minutes"] += int(t["frames"]) / FPS / 60.0
    return out


def format_summary(summary: dict[str, dict[str, dict[str, float]]]) -> str:
    lines = [f"{'split':<6} {'class':<11} {'takes':>6} {'frames':>8} {'minutes':>8}"]
    for split in sorted(summary):
        rows = summary[split]
        extra = sorted(set(rows) - set(ACTIVITY_CLASSES) - {"all"})
        order = ["all"] + [c for c in ACTIVITY_CLASSES if c in rows] + extra
        for cls in order:
            c = rows[cls]
            lines.append(f"{split:<6} {cls:<11} {c['takes']:>6} {c['frames']:>8} {c['minutes']:>8.2f}")
    return "\n".join(lines)
