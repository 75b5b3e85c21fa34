"""Acclaim ASF/AMC (CMU's original mocap format, also HDM05): reader, writer, conversion to a SourceMotion.

ASF (skeleton): ``:units`` (``length L``: lengths are in units of 1/L inch, CMU's 0.45 gives 0.056444 m;
``angle deg|rad``), ``:root`` (``order`` of the AMC root values, ``axis`` order and ``orientation``, ``position``),
``:bonedata`` (per bone ``name``, ``direction`` (unit vector in the world rest frame), ``length``, ``axis a b c
ORDER`` (the bone frame C, Euler angles applied in ORDER about fixed axes: ``XYZ`` -> C = Rz Ry Rx), ``dof`` (the
AMC value order, e.g. ``rx ry rz``; ``limits`` are ignored)) and ``:hierarchy``.
AMC (motion): per frame its number (any start: some CMU files are trimmed) then ``bone v1 v2 ...`` lines.

Conventions (those of CMU's reference player): a bone's motion rotation M is the product of its dof rotations
applied in the listed order about fixed axes (``rx ry rz`` -> M = Rz Ry Rx); its rotation relative to the parent,
in world-aligned rest axes, is L = C M C^-1; the root's is C_root M_root C_root^-1 with C_root from ``axis`` and
``orientation``, and its AMC translation is its world position. A bone starts at its parent's end and ends at
start + length * (global rotation) direction. :func:`asf_amc_to_source` expresses this as a BVH-like
:class:`~.source.SourceMotion` (one joint per bone, at its start; rest offsets length * direction of the parent).
Finite but absurd values are refused like the BVH reader does (:mod:`.source` limits): bone lengths and root
positions beyond 10 km in metres, rotation dofs beyond 1e5 degrees, more than 2^24 joint-frames.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from pip_kinematics.core.data.errors import MotionFileError
from pip_kinematics.core.data.retarget import find_skeleton_map
from pip_kinematics.core.data.source import (INCH_M, MAX_ANGLE_DEG, MAX_JOINT_FRAMES, SourceMotion, check_translation_m, open_text_for_write,
                     read_text)

__all__ = ["AsfBone", "AsfSkeleton", "AmcMotion", "read_asf", "parse_asf", "read_amc", "parse_amc",
           "asf_amc_to_source", "read_asf_amc", "write_asf", "write_amc", "axis_matrix", "dof_matrix"]

_ROT_DOFS = ("rx", "ry", "rz")
_ROOT_TOKENS = ("TX", "TY", "TZ", "RX", "RY", "RZ")


@dataclass(frozen=True, eq=False)
class AsfBone:
    """One ASF bone: ``direction`` (3,) unit vector (world rest frame), ``length`` (ASF units), ``axis`` (3,)
    angles (file angle unit) applied in ``axis_order`` about fixed axes, ``dof`` (subset of rx ry rz, in AMC order)."""

    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis_order: str = "XYZ"
    dof: tuple[str, ...] = ()
    id: int | None = None


@dataclass(frozen=True, eq=False)
class AsfSkeleton:
    """An ASF file. ``hierarchy``: parent name -> child names ("root" is the root); ``units_length``: the
    ``:units length`` value L (lengths in 1/L inch); ``angle_unit`` "deg" or "rad"."""

    bones: tuple[AsfBone, ...]
    hierarchy: dict[str, tuple[str, ...]]
    units_length: float = 0.45
    angle_unit: str = "deg"
    root_order: tuple[str, ...] = _ROOT_TOKENS
    root_axis_order: str = "XYZ"
    root_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    root_orientation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = "VICON"
    path: str = "<asf>"

    @property
    def length_unit_m(self) -> float:
        """Metres per ASF length unit (1/L inch; CMU: 0.0254 / 0.45 = 0.056444 m)."""
        return INCH_M / self.units_length

    def bone(self, name: str) -> AsfBone:
        for b in self.bones:
            if b.name == name:
                return b
        raise KeyError(name)

    def order(self) -> list[tuple[str, str]]:
        """(bone, parent) pairs in depth-first order from the root (parents first)."""
        out: list[tuple[str, str]] = []
        stack = [("root", c) for c in reversed(self.hierarchy.get("root", ()))]
        while stack:
            p, b = stack.pop()
            out.append((b, p))
            stack.extend((b, c) for c in reversed(self.hierarchy.get(b, ())))
        return out


@dataclass(frozen=True, eq=False)
class AmcMotion:
    """AMC values: ``frame_numbers`` (N,) as in the file; ``values`` bone -> (N, k) in file order and units."""

    frame_numbers: np.ndarray
    values: dict[str, np.ndarray]
    angle_unit: str = "deg"
    path: str = "<amc>"

    @property
    def num_frames(self) -> int:
        return int(len(self.frame_numbers))


def axis_matrix(angles, order: str = "XYZ", degrees: bool = True) -> np.ndarray:
    """ASF axis frame C: rotations about fixed axes applied in ``order`` (``XYZ`` -> Rz Ry Rx)."""
    return Rotation.from_euler(order.lower(), np.asarray(angles, dtype=np.float64), degrees=degrees).as_matrix()


def dof_matrix(values, dofs: tuple[str, ...], degrees: bool = True) -> np.ndarray:
    """Motion rotation M (..., 3, 3) of rotation dof values (..., k) applied in the listed order about fixed axes."""
    values = np.asarray(values, dtype=np.float64)
    seq = "".join(d[1] for d in dofs)
    lead = values.shape[:-1]
    if not seq:
        return np.broadcast_to(np.eye(3), lead + (3, 3)).copy()
    flat = values.reshape(-1, len(seq))
    return Rotation.from_euler(seq, flat, degrees=degrees).as_matrix().reshape(lead + (3, 3))


# --- ASF ------------------------------------------------------------------------------------------------

def _floats(path: str, line: int, toks: list[str], n: int, what: str) -> np.ndarray:
    if len(toks) < n:
        raise MotionFileError(path, line, f"{what}: expected {n} numbers, found {len(toks)}")
    try:
        v = np.array([float(t) for t in toks[:n]])
    except ValueError:
        raise MotionFileError(path, line, f"{what}: {' '.join(toks[:n])!r} is not numeric") from None
    if not np.all(np.isfinite(v)):
        raise MotionFileError(path, line, f"{what}: non-finite value")
    return v


def parse_asf(text: str, path: str = "<asf>") -> AsfSkeleton:
    """Parse ASF text; raises :class:`MotionFileError` with the line for malformed input."""
    lines = text.splitlines()
    section = None
    units_length, angle_unit = 1.0, "deg"
    root_order, root_axis = _ROOT_TOKENS, "XYZ"
    root_pos, root_ori = np.zeros(3), np.zeros(3)
    name = ""
    bones: list[AsfBone] = []
    bones_lines: list[int] = []
    cur: dict | None = None
    hierarchy: dict[str, tuple[str, ...]] = {}
    in_hier = False
    seen_hierarchy_end = False
    seen = set()
    for k, raw in enumerate(lines):
        ln = k + 1
        s = raw.split("#", 1)[0].strip()
        if not s:
            continue
        toks = s.split()
        key = toks[0]
        if key.startswith(":"):
            if cur is not None:
                raise MotionFileError(path, ln, f"bone {cur.get('name', '?')!r}: 'begin' without 'end'")
            if in_hier:
                raise MotionFileError(path, ln, "':hierarchy' without 'end'")
            section = key.lower()
            seen.add(section)
            if section == ":name":
                name = " ".join(toks[1:])
            elif section == ":hierarchy":
                seen_hierarchy_end = False
            continue
        if section == ":units":
            if key == "length":
                units_length = float(_floats(path, ln, toks[1:], 1, "units length")[0])
                if units_length <= 0:
                    raise MotionFileError(path, ln, "units length must be positive")
            elif key == "angle":
                if len(toks) < 2 or toks[1].lower() not in ("deg", "rad"):
                    raise MotionFileError(path, ln, "units angle must be 'deg' or 'rad'")
                angle_unit = toks[1].lower()
        elif section == ":root":
            if key == "order":
                tk = tuple(t.upper() for t in toks[1:])
                if not tk or any(t not in _ROOT_TOKENS for t in tk) or len(set(tk)) != len(tk):
                    raise MotionFileError(path, ln, f"root order {' '.join(toks[1:])!r}: expected TX TY TZ RX RY RZ "
                                                    "in some order")
                root_order = tk
            elif key == "axis":
                root_axis = _axis_order(path, ln, toks[1:2])
            elif key == "position":
                root_pos = _floats(path, ln, toks[1:], 3, "root position")
            elif key == "orientation":
                root_ori = _floats(path, ln, toks[1:], 3, "root orientation")
        elif section == ":bonedata":
            if key == "begin":
                if cur is not None:
                    raise MotionFileError(path, ln, "'begin' inside a bone")
                cur = {"line": ln}
            elif key == "end":
                if cur is None:
                    raise MotionFileError(path, ln, "'end' without 'begin'")
                bones.append(_make_bone(path, cur))
                bones_lines.append(cur["line"])
                cur = None
            elif cur is None:
                raise MotionFileError(path, ln, f"{key!r} outside a bone's begin/end")
            elif key == "id":
                cur["id"] = int(_floats(path, ln, toks[1:], 1, "id")[0])
            elif key == "name":
                if len(toks) < 2:
                    raise MotionFileError(path, ln, "bone without a name")
                cur["name"] = toks[1]
            elif key == "direction":
                cur["direction"] = (_floats(path, ln, toks[1:], 3, "direction"), ln)
            elif key == "length":
                cur["length"] = float(_floats(path, ln, toks[1:], 1, "length")[0])
            elif key == "axis":
                ang = _floats(path, ln, toks[1:], 3, "axis")
                cur["axis"] = (ang, _axis_order(path, ln, toks[4:5] or ["XYZ"]))
            elif key == "dof":
                dofs = tuple(t.lower() for t in toks[1:])
                bad = [d for d in dofs if d not in _ROT_DOFS]
                if bad:
                    raise MotionFileError(path, ln, f"dof {bad[0]!r} not supported (rotation dofs rx ry rz only)")
                if len(set(dofs)) != len(dofs):
                    raise MotionFileError(path, ln, "repeated dof")
                cur["dof"] = dofs
            elif key == "limits" or key.startswith("("):
                pass
            else:
                pass  # bodymass, cofmass, ... : not needed
        elif section == ":hierarchy":
            if key == "begin":
                in_hier = True
            elif key == "end":
                in_hier = False
                seen_hierarchy_end = True
            elif in_hier:
                if toks[0] in hierarchy:
                    hierarchy[toks[0]] = hierarchy[toks[0]] + tuple(toks[1:])
                else:
                    hierarchy[toks[0]] = tuple(toks[1:])
            else:
                raise MotionFileError(path, ln, f"{key!r} outside the hierarchy's begin/end")
    last = len(lines)
    if cur is not None:
        raise MotionFileError(path, last, f"truncated: bone {cur.get('name', '?')!r} has no 'end'")
    if ":bonedata" not in seen:
        raise MotionFileError(path, last, "no :bonedata section (truncated or not an ASF file)")
    if ":hierarchy" not in seen or in_hier or not seen_hierarchy_end:
        raise MotionFileError(path, last, "truncated: no complete :hierarchy section")
    names = [b.name for b in bones]
    if len(set(names)) != len(names):
        raise MotionFileError(path, None, "duplicate bone names", field="bonedata")
    known = set(names) | {"root"}
    for parent, kids in hierarchy.items():
        for b in (parent,) + kids:
            if b not in known:
                raise MotionFileError(path, None, f"unknown bone {b!r}", field="hierarchy")
    asf = AsfSkeleton(bones=tuple(bones), hierarchy=hierarchy, units_length=units_length, angle_unit=angle_unit,
                      root_order=root_order, root_axis_order=root_axis, root_position=root_pos,
                      root_orientation=root_ori, name=name or "VICON", path=path)
    order = asf.order()
    placed = [b for b, _ in order]
    if len(set(placed)) != len(placed):
        raise MotionFileError(path, None, "a bone has two parents or the hierarchy has a cycle", field="hierarchy")
    missing = set(names) - set(placed)
    if missing:
        raise MotionFileError(path, None, f"bone(s) not attached to the root: {sorted(missing)}", field="hierarchy")
    unit = asf.length_unit_m
    check_translation_m(np.array([b.length for b in bones]) * unit, "bone length", path,
                        lambda k: bones_lines[k])
    check_translation_m(root_pos * unit, "root position", path)
    return asf


def _axis_order(path: str, ln: int, toks: list[str]) -> str:
    o = (toks[0] if toks else "").upper()
    if len(o) != 3 or sorted(o) != ["X", "Y", "Z"]:
        raise MotionFileError(path, ln, f"axis order {o!r}: expected a permutation of XYZ")
    return o


def _make_bone(path: str, cur: dict) -> AsfBone:
    ln = cur["line"]
    for key in ("name", "direction", "length"):
        if key not in cur:
            raise MotionFileError(path, ln, f"bone {cur.get('name', '?')!r}: missing '{key}'")
    d, dln = cur["direction"]
    n = np.linalg.norm(d)
    if n < 1e-12:
        raise MotionFileError(path, dln, f"bone {cur['name']!r}: zero direction")
    if cur["length"] < 0:
        raise MotionFileError(path, ln, f"bone {cur['name']!r}: negative length")
    ang, order = cur.get("axis", (np.zeros(3), "XYZ"))
    return AsfBone(name=cur["name"], direction=d / n, length=float(cur["length"]), axis=ang, axis_order=order,
                   dof=cur.get("dof", ()), id=cur.get("id"))


def read_asf(path: str | os.PathLike) -> AsfSkeleton:
    """Read a plain or gzip ASF file."""
    p = os.fspath(path)
    return parse_asf(read_text(p), p)


# --- AMC ------------------------------------------------------------------------------------------------

def parse_amc(text: str, asf: AsfSkeleton, path: str = "<amc>") -> AmcMotion:
    """Parse AMC text against ``asf``: every bone with dofs (and the root) must appear once in every frame with
    its number of values; frame numbers must be consecutive (any start)."""
    lines = text.splitlines()
    counts: dict[str, int] = {"root": len(asf.root_order)}
    for b in asf.bones:
        if b.dof:
            counts[b.name] = len(b.dof)
    dofless = {b.name for b in asf.bones if not b.dof}
    angle_unit = asf.angle_unit
    slot = {name: k for k, name in enumerate(counts)}
    width = [counts[n] for n in counts]
    starts = np.concatenate([[0], np.cumsum(width)])
    total = int(starts[-1])

    frame_numbers: list[int] = []
    frame_lines: list[int] = []
    rows: list[list[str]] = []      # flat value tokens per frame, in slot order
    row_lines: list[list[int]] = []
    cur: list[list[str] | None] | None = None
    cur_lines: list[int] = []
    header_done = False

    def close_frame(ln_next: int) -> None:
        if cur is None:
            return
        for name, k in slot.items():
            if cur[k] is None:
                raise MotionFileError(path, ln_next if ln_next else len(lines),
                                      f"frame {frame_numbers[-1]}: bone {name!r} missing"
                                      + (" (truncated file?)" if ln_next == 0 else ""))
        rows.append([t for part in cur for t in part])  # type: ignore[union-attr]
        row_lines.append(cur_lines)

    for k, raw in enumerate(lines):
        ln = k + 1
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith(":"):
            if header_done:
                raise MotionFileError(path, ln, f"header keyword {s!r} after the first frame")
            if s.upper().startswith(":RADIANS"):
                angle_unit = "rad"
            elif s.upper().startswith(":DEGREES"):
                angle_unit = "deg"
            continue
        toks = s.split()
        if len(toks) == 1 and toks[0].lstrip("-").isdigit():
            close_frame(ln)
            num = int(toks[0])
            if frame_numbers and num != frame_numbers[-1] + 1:
                raise MotionFileError(path, ln, f"frame number {num} after {frame_numbers[-1]} (frames must be "
                                                "consecutive)")
            frame_numbers.append(num)
            frame_lines.append(ln)
            cur = [None] * len(slot)
            cur_lines = [ln] * len(slot)
            header_done = True
            continue
        if cur is None:
            raise MotionFileError(path, ln, f"expected a frame number, found {s[:40]!r}")
        name = toks[0]
        if name in dofless and len(toks) == 1:
            continue
        if name not in slot:
            if name in dofless:
                raise MotionFileError(path, ln, f"bone {name!r} has no dof in the ASF but values here")
            raise MotionFileError(path, ln, f"unknown bone {name!r} (not in {os.path.basename(asf.path)})")
        j = slot[name]
        if cur[j] is not None:
            raise MotionFileError(path, ln, f"bone {name!r} twice in frame {frame_numbers[-1]}")
        if len(toks) - 1 != counts[name]:
            raise MotionFileError(path, ln, f"bone {name!r}: expected {counts[name]} values, found {len(toks) - 1}")
        cur[j] = toks[1:]
        cur_lines[j] = ln
    if cur is None:
        raise MotionFileError(path, max(len(lines), 1), "no frames (truncated or not an AMC file)")
    close_frame(0)
    try:
        data = np.array(rows, dtype=np.float64)
    except ValueError:
        data = None
    if data is None or not np.all(np.isfinite(data)):
        for r, (row, lns) in enumerate(zip(rows, row_lines)):
            for name, j in slot.items():
                for t in row[starts[j]:starts[j + 1]]:
                    try:
                        ok = np.isfinite(float(t))
                    except ValueError:
                        ok = False
                    if not ok:
                        raise MotionFileError(path, lns[j], f"bone {name!r}: {t[:30]!r} is not a finite number")
    data = data.reshape(len(rows), total)
    values = {name: data[:, starts[j]:starts[j + 1]] for name, j in slot.items()}
    max_angle = MAX_ANGLE_DEG if angle_unit == "deg" else np.radians(MAX_ANGLE_DEG)
    for name, j in slot.items():
        v = values[name]
        is_t = [t[0] == "T" for t in asf.root_order] if name == "root" else [False] * v.shape[1]
        rcols = [c for c, t in enumerate(is_t) if not t]
        bad = np.abs(v[:, rcols]) > max_angle
        if bad.any():
            r = int(np.argmax(bad.any(axis=1)))
            raise MotionFileError(path, row_lines[r][j], f"bone {name!r}: rotation {np.abs(v[r, rcols]).max():.6g} "
                                                         f"{angle_unit} is beyond the bound of {max_angle:g}")
        if any(is_t):
            check_translation_m(v[:, [c for c, t in enumerate(is_t) if t]] * asf.length_unit_m, "root translation",
                                path, lambda r: row_lines[r][j])
    return AmcMotion(frame_numbers=np.array(frame_numbers), values=values, angle_unit=angle_unit, path=path)


def read_amc(path: str | os.PathLike, asf: AsfSkeleton) -> AmcMotion:
    """Read a plain or gzip AMC file against its skeleton."""
    p = os.fspath(path)
    return parse_amc(read_text(p), asf, p)


def asf_amc_to_source(asf: AsfSkeleton, amc: AmcMotion, *, name: str | None = None,
                      fps: float = 120.0) -> SourceMotion:
    """The take as a BVH-like :class:`SourceMotion` (ASF axes, y up; ASF length units; ``fps``: AMC stores no
    rate, CMU's is 120 Hz)."""
    order = asf.order()
    joint_names = ("root",) + tuple(b for b, _ in order)
    index = {n: k for k, n in enumerate(joint_names)}
    parents = (-1,) + tuple(index[p] for _, p in order)
    n_j = len(joint_names)
    deg = amc.angle_unit == "deg"
    axis_deg = asf.angle_unit == "deg"
    offsets = np.zeros((n_j, 3))
    offsets[0] = asf.root_position
    end_sites: dict[int, np.ndarray] = {}
    bones = {b.name: b for b in asf.bones}
    for j in range(1, n_j):
        b = bones[joint_names[j]]
        p = parents[j]
        if p > 0:
            pb = bones[joint_names[p]]
            offsets[j] = pb.length * pb.direction
        if not asf.hierarchy.get(b.name):
            end_sites[j] = b.length * b.direction
    n = amc.num_frames
    if n * n_j > MAX_JOINT_FRAMES:
        raise MotionFileError(amc.path, None, f"{n} frames x {n_j} bones is beyond the limit of {MAX_JOINT_FRAMES} "
                                              "joint-frames")
    local = np.empty((n, n_j, 3, 3))
    local[:] = np.eye(3)
    # root: translation by 'order', rotation C M C^-1 (M from the R tokens in order)
    rv = amc.values["root"]
    trans = np.broadcast_to(asf.root_position, (n, 3)).copy()
    rdofs = []
    rcols = []
    for c, tokname in enumerate(asf.root_order):
        if tokname[0] == "T":
            trans[:, "XYZ".index(tokname[1])] = rv[:, c]
        else:
            rdofs.append("r" + tokname[1].lower())
            rcols.append(c)
    c_root = axis_matrix(asf.root_orientation, asf.root_axis_order, degrees=axis_deg)
    m_root = dof_matrix(rv[:, rcols], tuple(rdofs), degrees=deg)
    local[:, 0] = c_root @ m_root @ c_root.T
    # bones grouped by dof sequence: one scipy call per group
    groups: dict[tuple[str, ...], list[int]] = {}
    for j in range(1, n_j):
        b = bones[joint_names[j]]
        if b.dof:
            groups.setdefault(b.dof, []).append(j)
    for dofs, joints in groups.items():
        vals = np.stack([amc.values[joint_names[j]] for j in joints], axis=1)  # (N, k, d)
        m = dof_matrix(vals, dofs, degrees=deg)                                   # (N, k, 3, 3)
        c = np.stack([axis_matrix(bones[joint_names[j]].axis, bones[joint_names[j]].axis_order, axis_deg)
                      for j in joints])                                         # (k, 3, 3)
        local[:, joints] = c[None] @ m @ np.swapaxes(c, -1, -2)[None]
    channels = (tuple(asf.root_order),) + tuple(bones[joint_names[j]].dof for j in range(1, n_j))
    base = name or _take_name(amc.path)
    return SourceMotion(name=base, path=amc.path, joint_names=joint_names, parents=parents, offsets=offsets,
                        local_rot=local, translations={0: trans}, frame_time=1.0 / fps,
                        length_unit_m=asf.length_unit_m, end_sites=end_sites, channels=channels, up_axis="y",
                        format="asf/amc")


def read_asf_amc(amc_path: str | os.PathLike, asf: AsfSkeleton | str | os.PathLike | None = None, *,
                 fps: float = 120.0) -> SourceMotion:
    """Read an AMC take (plain or gzip) with its ASF (a path, a parsed skeleton, or None: ``NN.asf`` next to
    ``NN_MM.amc``)."""
    p = os.fspath(amc_path)
    if asf is None:
        asf = default_asf_path(p)
    if not isinstance(asf, AsfSkeleton):
        asf = read_asf(asf)
    src = asf_amc_to_source(asf, read_amc(p, asf), fps=fps)
    smap = find_skeleton_map(src.joint_names)
    return replace(src, kind=smap.name) if smap is not None else src


def default_asf_path(amc_path: str) -> str:
    """``.../14/14_27.amc(.gz)`` -> ``.../14/14.asf`` (CMU layout)."""
    d, base = os.path.split(amc_path)
    subject = base.split("_", 1)[0].split(".", 1)[0]
    for cand in (f"{subject}.asf", f"{subject}.asf.gz", f"{subject}.ASF"):
        if os.path.exists(os.path.join(d, cand)):
            return os.path.join(d, cand)
    raise MotionFileError(amc_path, None, f"no skeleton file {subject}.asf beside it: pass asf=...")


def _take_name(path: str) -> str:
    base = os.path.basename(path)
    for ext in (".gz", ".amc", ".AMC"):
        if base.endswith(ext):
            base = base[: -len(ext)]
    return base


# --- writers (round-trip tests, small converters) -------------------------------------------------------

def _fmt(v: float) -> str:
    return f"{v:.10g}"


def write_asf(path: str | os.PathLike, asf: AsfSkeleton) -> None:
    """Write ``asf`` as an ASF file (gzip when the name ends with .gz)."""
    out = ["# ASF written by pip_kinematics", ":version 1.10", f":name {asf.name}", ":units", "  mass 1.0",
           f"  length {_fmt(asf.units_length)}", f"  angle {asf.angle_unit}", ":documentation",
           "  pip_kinematics round-trip file", ":root", f"   order {' '.join(asf.root_order)}",
           f"   axis {asf.root_axis_order}", "   position " + " ".join(_fmt(v) for v in asf.root_position),
           "   orientation " + " ".join(_fmt(v) for v in asf.root_orientation), ":bonedata"]
    for k, b in enumerate(asf.bones):
        out += ["  begin", f"     id {b.id if b.id is not None else k + 1}", f"     name {b.name}",
                "     direction " + " ".join(_fmt(v) for v in b.direction), f"     length {_fmt(b.length)}",
                "     axis " + " ".join(_fmt(v) for v in b.axis) + f"  {b.axis_order}"]
        if b.dof:
            out.append("    dof " + " ".join(b.dof))
            out.append("    limits " + "\n           ".join("(-180.0 180.0)" for _ in b.dof))
        out.append("  end")
    out += [":hierarchy", "  begin"]
    for parent, kids in asf.hierarchy.items():
        if kids:
            out.append(f"    {parent} {' '.join(kids)}")
    out.append("  end")
    with open_text_for_write(path) as fh:
        fh.write("\n".join(out) + "\n")


def write_amc(path: str | os.PathLike, asf: AsfSkeleton, amc: AmcMotion) -> None:
    """Write AMC values (root first, then bones in ASF order; frame numbers as given)."""
    names = ["root"] + [b.name for b in asf.bones if b.dof]
    out = ["#!OML:ASF " + os.path.basename(asf.path), ":FULLY-SPECIFIED",
           ":DEGREES" if amc.angle_unit == "deg" else ":RADIANS"]
    with open_text_for_write(path) as fh:
        fh.write("\n".join(out) + "\n")
        for f, num in enumerate(amc.frame_numbers):
            fh.write(f"{int(num)}\n")
            for nm in names:
                fh.write(nm + " " + " ".join(_fmt(v) for v in amc.values[nm][f]) + "\n")
