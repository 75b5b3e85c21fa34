"""BVH (Biovision hierarchy) reader and writer: any hierarchy, any channel order, any frame time, plain or gzip.

Semantics (the common ones): a joint's ``OFFSET`` is its rest position in its parent's frame; rotation channels
are intrinsic Euler angles in degrees in the listed order (``Zrotation Xrotation Yrotation`` -> R = Rz Rx Ry);
position channels (on any joint) REPLACE the corresponding offset component (on the root: world position).
The reader is strict: a missing ``MOTION`` section, a wrong number of values on a line, a non-numeric or
non-finite value, fewer frames than ``Frames:`` declares, ... raise :class:`MotionFileError` naming the line.
So do finite but absurd values (:mod:`.source` limits): a frame time outside [1/2000, 1] s, a position beyond
10 km once in metres, an Euler angle beyond 1e5 degrees, more than 2^24 joint-frames.

:func:`read_bvh` returns a :class:`~.source.SourceMotion` (source axes, source units; the length unit is inferred
from the leg length unless given). :func:`detect_rest_frames` finds the CMU conversions' added T-pose frame 0 and
the Daz blend frames after it (the reader marks them; retargeting drops them).
"""
from __future__ import annotations

import os
import warnings
from dataclasses import replace
from itertools import chain

import numpy as np
from scipy.spatial.transform import Rotation

from pip_kinematics.core.data.errors import MotionFileError
from pip_kinematics.core.data.retarget import find_skeleton_map
from pip_kinematics.core.data.source import (MAX_ANGLE_DEG, MAX_FRAME_TIME_S, MAX_JOINT_FRAMES, MAX_TRANSLATION_M, MIN_FRAME_TIME_S,
                     LENGTH_UNITS_M, SourceMotion, check_translation_m, detect_length_unit, open_text_for_write,
                     read_text)

__all__ = ["read_bvh", "parse_bvh", "write_bvh", "detect_rest_frames", "euler_intrinsic_deg", "CHANNEL_NAMES"]

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CHANNEL_CANON = {c.lower(): c for c in CHANNEL_NAMES}
#: Raw offsets beyond this (source units) are garbage whatever the unit turns out to be (10 km in mm).
_MAX_RAW_OFFSET = MAX_TRANSLATION_M / min(LENGTH_UNITS_M.values())


class _Tokens:
    """Whitespace tokens of the HIERARCHY part with their 1-based line numbers."""

    def __init__(self, lines: list[str], path: str, stop_line: int) -> None:
        self.items: list[tuple[str, int]] = []
        for k, line in enumerate(lines[:stop_line]):
            self.items.extend((t, k + 1) for t in line.split())
        self.pos = 0
        self.path = path
        self.last_line = stop_line + 1  # the MOTION line: where a cut-short hierarchy ends

    def error(self, problem: str, line: int | None = None) -> MotionFileError:
        if line is None:
            line = self.items[self.pos][1] if self.pos < len(self.items) else self.last_line
        return MotionFileError(self.path, line, problem)

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error(f"unexpected end of the hierarchy, expected {what}")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok != word and tok.upper() != word.upper():
            raise self.error(f"expected {word!r}, found {tok!r}", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            v = float(tok)
        except ValueError:
            raise self.error(f"{what}: {tok!r} is not a number", line) from None
        if not np.isfinite(v):
            raise self.error(f"{what}: {tok!r} is not finite", line)
        return v

    def rest_of_line(self, line: int) -> list[str]:
        out = []
        while self.pos < len(self.items) and self.items[self.pos][1] == line and self.items[self.pos][0] != "{":
            out.append(self.items[self.pos][0])
            self.pos += 1
        return out


def _parse_hierarchy(tok: _Tokens):
    names: list[str] = []
    seen: set[str] = set()           # a set: a hostile 10^5-joint hierarchy must not take quadratic time
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}

    offset_lines: list[int] = []     # line of each joint's OFFSET
    last_offset_line = [0]

    def offset(what: str) -> tuple[float, float, float]:
        line = tok.expect("OFFSET")
        xyz = (tok.number(f"{what} OFFSET x"), tok.number(f"{what} OFFSET y"), tok.number(f"{what} OFFSET z"))
        if max(map(abs, xyz)) > _MAX_RAW_OFFSET:
            raise tok.error(f"{what} OFFSET {max(map(abs, xyz)):.6g} is beyond any physical bone "
                            f"({MAX_TRANSLATION_M:g} m even in mm)", line)
        last_offset_line[0] = line
        return xyz

    # iterative descent: stack of joint indices whose '{' is open
    tok.expect("HIERARCHY")
    kw, line = tok.next("ROOT")
    if kw.upper() != "ROOT":
        raise tok.error(f"expected 'ROOT', found {kw!r}", line)
    pending: tuple[int, int] | None = (-1, line)  # (parent, line of the ROOT/JOINT keyword)
    stack: list[int] = []
    while True:
        if pending is not None:
            parent, line = pending
            pending = None
            name_toks = tok.rest_of_line(line)
            if not name_toks:
                raise tok.error("joint without a name", line)
            name = " ".join(name_toks)
            if name in seen:
                raise tok.error(f"duplicate joint name {name!r}", line)
            seen.add(name)
            tok.expect("{")
            j = len(names)
            names.append(name)
            parents.append(parent)
            offsets.append(offset(f"joint {name!r}"))
            offset_lines.append(last_offset_line[0])
            chans: tuple[str, ...] = ()
            if (tok.peek() or "").upper() == "CHANNELS":
                tok.next("CHANNELS")
                n = tok.number(f"joint {name!r} CHANNELS count")
                if n != int(n) or not 0 <= n <= 6:
                    raise tok.error(f"joint {name!r}: channel count {n:g} is not an integer in 0..6")
                lst = []
                for _ in range(int(n)):
                    c, cl = tok.next(f"channel name of joint {name!r}")
                    if c.lower() not in _CHANNEL_CANON:
                        raise tok.error(f"joint {name!r}: unknown channel {c!r} (or fewer channels than declared)",
                                        cl)
                    lst.append(_CHANNEL_CANON[c.lower()])
                if len(set(lst)) != len(lst):
                    raise tok.error(f"joint {name!r}: repeated channel in {lst}")
                chans = tuple(lst)
            channels.append(chans)
            stack.append(j)
            continue
        if not stack:
            break
        kw, line = tok.next("'JOINT', 'End Site' or '}'")
        up = kw.upper()
        if up == "JOINT":
            pending = (stack[-1], line)
        elif up == "END":
            tok.expect("Site")
            tok.expect("{")
            j = stack[-1]
            site = np.array(offset(f"End Site of {names[j]!r}"))
            end_sites.setdefault(j, site)
            tok.expect("}")
        elif kw == "}":
            stack.pop()
        else:
            raise tok.error(f"expected 'JOINT', 'End Site' or '}}', found {kw!r}", line)
    if tok.peek() is not None:
        kw, line = tok.next("")
        if kw.upper() == "ROOT":
            raise tok.error("a second ROOT: only one skeleton per file is supported", line)
        raise tok.error(f"unexpected {kw!r} after the hierarchy", line)
    return names, parents, np.array(offsets, dtype=np.float64), channels, end_sites, offset_lines


def _header_value(lines: list[str], k: int, key: str, path: str) -> str:
    """Value of a ``Key: value`` line at index k (``Frames: 10``, ``Frame Time: 0.0083``)."""
    if k >= len(lines):
        raise MotionFileError(path, len(lines), f"truncated: missing the '{key}:' line")
    line = lines[k].strip()
    norm = " ".join(line.replace(":", " : ").split())
    want = " ".join(key.split()) + " :"
    if not norm.lower().startswith(want.lower()):
        raise MotionFileError(path, k + 1, f"expected '{key}: ...', found {line[:40]!r}")
    value = norm[len(want):].strip()
    if not value or len(value.split()) != 1:
        raise MotionFileError(path, k + 1, f"'{key}:' needs one value, found {value!r}")
    return value


def _parse_motion(lines: list[str], motion_idx: int, n_channels: int, n_joints: int, path: str):
    """(data (N, C), frame time s, 1-based line of each frame (N,))."""
    frames_s = _header_value(lines, motion_idx + 1, "Frames", path)
    try:
        n_frames = int(frames_s)
    except ValueError:
        raise MotionFileError(path, motion_idx + 2, f"Frames: {frames_s!r} is not an integer") from None
    if n_frames <= 0:
        raise MotionFileError(path, motion_idx + 2, f"Frames: {n_frames} (a take needs at least one frame)")
    if n_frames * max(n_joints, 1) > MAX_JOINT_FRAMES:
        raise MotionFileError(path, motion_idx + 2, f"Frames: {n_frames} x {n_joints} joints is beyond the limit of "
                                                    f"{MAX_JOINT_FRAMES} joint-frames")
    ft_s = _header_value(lines, motion_idx + 2, "Frame Time", path)
    try:
        frame_time = float(ft_s)
    except ValueError:
        raise MotionFileError(path, motion_idx + 3, f"Frame Time: {ft_s!r} is not a number") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise MotionFileError(path, motion_idx + 3, f"Frame Time must be positive, got {ft_s}")
    if not MIN_FRAME_TIME_S <= frame_time <= MAX_FRAME_TIME_S:
        raise MotionFileError(path, motion_idx + 3, f"Frame Time {ft_s} s is outside [1/2000, 1] s (2 kHz to 1 Hz)")

    first = motion_idx + 3  # index of the first data line
    toks = [ln.split() for ln in lines[first:]]
    counts = np.fromiter((len(t) for t in toks), dtype=np.int64, count=len(toks))
    nonblank = np.flatnonzero(counts)
    bad = nonblank[counts[nonblank] != n_channels]
    if bad.size and (len(nonblank) <= n_frames or bad[0] < nonblank[n_frames]):
        k = int(bad[0])
        raise MotionFileError(path, first + k + 1,
                              f"frame {int(np.searchsorted(nonblank, k))}: expected {n_channels} values, "
                              f"found {int(counts[k])}" + (" (truncated file?)" if k == nonblank[-1] else ""))
    if len(nonblank) < n_frames:
        raise MotionFileError(path, len(lines),
                              f"truncated: 'Frames: {n_frames}' declared but only {len(nonblank)} frames present")
    if len(nonblank) > n_frames:
        raise MotionFileError(path, first + int(nonblank[n_frames]) + 1,
                              f"more data lines than 'Frames: {n_frames}' declares")
    used = [toks[k] for k in nonblank]
    try:
        data = np.array(list(chain.from_iterable(used)), dtype=np.float64)
    except ValueError:
        data = None
    if data is None or not np.all(np.isfinite(data)):
        for k, row in zip(nonblank, used):
            for t in row:
                try:
                    ok = np.isfinite(float(t))
                except ValueError:
                    ok = False
                if not ok:
                    raise MotionFileError(path, first + int(k) + 1, f"{t[:30]!r} is not a finite number")
    return data.reshape(n_frames, n_channels), frame_time, first + nonblank + 1


def _channel_columns(channels, suffix: str) -> list[int]:
    return [k for k, c in enumerate(c for chans in channels for c in chans) if c.endswith(suffix)]


def _check_angles(data: np.ndarray, channels, path: str, frame_lines: np.ndarray) -> None:
    """Refuse Euler-angle channel values beyond :data:`~.source.MAX_ANGLE_DEG` (naming the line)."""
    cols = _channel_columns(channels, "rotation")
    bad = np.abs(data[:, cols]) > MAX_ANGLE_DEG
    if bad.any():
        r, c = np.unravel_index(int(np.argmax(bad)), bad.shape)
        raise MotionFileError(path, int(frame_lines[r]), f"frame {r}: rotation channel value {data[r, cols[c]]:.6g} "
                                                         f"deg is beyond the bound of {MAX_ANGLE_DEG:g} deg")


def _check_positions(data: np.ndarray, channels, offsets: np.ndarray, offset_lines: list[int], end_sites: dict,
                     unit: float, path: str, frame_lines: np.ndarray) -> None:
    """Refuse positions (channels, offsets) beyond :data:`~.source.MAX_TRANSLATION_M` once in metres."""
    cols = _channel_columns(channels, "position")
    if cols:
        check_translation_m(data[:, cols] * unit, "position channel", path, lambda r: int(frame_lines[r]))
    check_translation_m(offsets * unit, "joint OFFSET", path, lambda j: offset_lines[j])
    for site in end_sites.values():
        check_translation_m(site * unit, "End Site OFFSET", path)


def parse_bvh(text: str, path: str = "<bvh>", *, name: str | None = None, length_unit_m: float | None = None,
              up_axis: str = "y") -> SourceMotion:
    """Parse BVH ``text`` (see module docstring). ``length_unit_m`` None: inferred from the legs (or cm)."""
    lines = text.splitlines()
    motion_idx = next((k for k, ln in enumerate(lines) if ln.strip().upper() == "MOTION"), None)
    if motion_idx is None:
        raise MotionFileError(path, max(len(lines), 1), "no MOTION section (truncated or not a BVH file)")
    tok = _Tokens(lines, path, motion_idx)
    names, parents, offsets, channels, end_sites, offset_lines = _parse_hierarchy(tok)
    n_channels = sum(len(c) for c in channels)
    data, frame_time, frame_lines = _parse_motion(lines, motion_idx, n_channels, len(names), path)
    _check_angles(data, channels, path, frame_lines)
    local_rot, translations = _channels_to_motion(data, channels, offsets)
    src = SourceMotion(
        name=name or _take_name(path), path=path, joint_names=tuple(names), parents=tuple(parents),
        offsets=offsets, local_rot=local_rot, translations=translations, frame_time=frame_time,
        length_unit_m=1.0, end_sites=end_sites, channels=tuple(channels), up_axis=up_axis, format="bvh")
    unit = length_unit_m if length_unit_m is not None else _infer_unit(src)
    _check_positions(data, channels, offsets, offset_lines, end_sites, unit, path, frame_lines)
    return replace(src, length_unit_m=float(unit))


def read_bvh(path: str | os.PathLike, *, length_unit_m: float | None = None, up_axis: str = "y",
             detect_rest: bool = True) -> SourceMotion:
    """Read a plain or gzip BVH file into a :class:`SourceMotion`.

    ``detect_rest``: mark an added T-pose frame 0 and blend frames (``rest_frames``, ``reference_frame``) with
    :func:`detect_rest_frames`; the frames themselves are kept.
    """
    p = os.fspath(path)
    src = parse_bvh(read_text(p), p, length_unit_m=length_unit_m, up_axis=up_axis)
    smap = find_skeleton_map(src.joint_names)
    if smap is not None:
        src = replace(src, kind=smap.name)
    if detect_rest:
        rest, ref = detect_rest_frames(src)
        if ref is not None and smap is not None and smap.blend_frames:
            # the run of fast frames ends at the blend's peak; the blend settles over a fixed number of frames
            rest = max(rest, 1 + smap.blend_frames)
        src = replace(src, rest_frames=min(rest, src.num_frames - 1), reference_frame=ref)
    return src


def _take_name(path: str) -> str:
    base = os.path.basename(path)
    for ext in (".gz", ".bvh", ".BVH"):
        if base.endswith(ext):
            base = base[: -len(ext)]
    return base


def _channels_to_motion(data: np.ndarray, channels, offsets: np.ndarray):
    """Channel values (N, C) -> local rotations (N, J, 3, 3) and animated translations {joint: (N, 3)}."""
    n = data.shape[0]
    n_j = len(channels)
    local = np.empty((n, n_j, 3, 3))
    local[:] = np.eye(3)
    groups: dict[str, list[tuple[int, list[int]]]] = {}
    translations: dict[int, np.ndarray] = {}
    col = 0
    for j, chans in enumerate(channels):
        rot_cols, seq = [], ""
        pos = None
        for c in chans:
            if c.endswith("rotation"):
                rot_cols.append(col)
                seq += c[0]
            else:
                if pos is None:
                    pos = np.broadcast_to(offsets[j], (n, 3)).copy()
                pos[:, "XYZ".index(c[0])] = data[:, col]
            col += 1
        if seq:
            groups.setdefault(seq, []).append((j, rot_cols))
        if pos is not None:
            translations[j] = pos
    for seq, members in groups.items():
        joints = [m[0] for m in members]
        cols = np.array([m[1] for m in members])  # (k, len(seq))
        ang = data[:, cols]                        # (N, k, len(seq))
        local[:, joints] = euler_intrinsic_deg(seq, ang)
    return local, translations


def _axis_matrices(axis: str, rad: np.ndarray) -> np.ndarray:
    c, s = np.cos(rad), np.sin(rad)
    out = np.zeros(rad.shape + (3, 3))
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_intrinsic_deg(seq: str, angles: np.ndarray) -> np.ndarray:
    """Intrinsic Euler angles (..., len(seq)) in degrees -> matrices (..., 3, 3): ``"ZXY"`` -> Rz Rx Ry
    (scipy's ``from_euler("ZXY")``, computed directly in numpy: ~20x faster on a whole take)."""
    rad = np.radians(np.asarray(angles, dtype=np.float64))
    out = _axis_matrices(seq[0].upper(), rad[..., 0])
    for k in range(1, len(seq)):
        out = out @ _axis_matrices(seq[k].upper(), rad[..., k])
    return out


def _infer_unit(src: SourceMotion) -> float:
    """Length unit from the longest root-to-leaf chain below the hips (thigh + shank ~ the two longest links)."""
    smap = find_skeleton_map(src.joint_names)
    if smap is not None:
        leg = smap.hip_to_ankle(src)
        if leg > 0:
            return detect_length_unit(leg)
    # unknown skeleton: the two longest consecutive links of any chain stand for thigh + shank
    lengths = np.linalg.norm(src.offsets, axis=1)
    best = 0.0
    for j, p in enumerate(src.parents):
        if p > 0:
            best = max(best, lengths[j] + lengths[p])
    return detect_length_unit(best) if best > 0 else 0.01


# --- rest-frame detection -----------------------------------------------------------------------------

def detect_rest_frames(src: SourceMotion, *, jump_factor: float = 4.0, min_jump: float = 0.05,
                       blend_factor: float = 4.0, max_blend: int = 16) -> tuple[int, int | None]:
    """(number of leading non-motion frames, index of the T-pose frame or None).

    Frame 0 is an added rest pose when the step 0 -> 1 is a jump: its joint angular change (RMS over joints of
    the local rotation change, rad) exceeds ``jump_factor`` x the take's median step and ``min_jump`` (the CMU
    Daz takes: 5-100x, the MotionBuilder ones 20-80x; ordinary takes ~1x). The Daz
    conversions then blend into the motion at ~10x normal speed: frames 1, 2, ... are dropped too while their
    step exceeds ``blend_factor`` x the median (at most ``max_blend``). Frame 0 is also reported as the T-pose
    reference (``reference_frame = 0``).
    """
    lr = src.local_rot
    n = lr.shape[0]
    if n < 4:
        return 0, None
    rel = np.swapaxes(lr[:-1], -1, -2) @ lr[1:]
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0)
    step = np.sqrt(np.mean(np.arccos(cos) ** 2, axis=1))  # (N-1,) RMS angle per step
    med = float(np.median(step))
    if not (step[0] > jump_factor * med and step[0] > min_jump):
        return 0, None
    k = 1
    while k < min(n - 2, max_blend + 1) and step[k] > blend_factor * med:
        k += 1
    return k, 0


# --- writer --------------------------------------------------------------------------------------------

def write_bvh(path: str | os.PathLike, src: SourceMotion, *, precision: int = 6) -> None:
    """Write ``src`` as BVH (gzip when ``path`` ends with .gz), using its ``channels`` layout (default: root
    ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, joints ``Zrotation Xrotation Yrotation``).

    Rotation channels must be 0 or 3 per joint; values are degrees, lengths in the source's units.
    """
    n_j = src.num_joints
    channels = list(src.channels) if src.channels else []
    if not channels:
        for j in range(n_j):
            rot = ("Zrotation", "Xrotation", "Yrotation")
            channels.append((("Xposition", "Yposition", "Zposition") + rot) if src.parents[j] < 0 or
                            j in src.translations else rot)
    n = src.num_frames
    children: dict[int, list[int]] = {j: [] for j in range(n_j)}
    for j, p in enumerate(src.parents):
        if p >= 0:
            children[p].append(j)
    roots = [j for j, p in enumerate(src.parents) if p < 0]
    if len(roots) != 1:
        raise ValueError("BVH needs exactly one root joint")
    order: list[int] = []               # the file lists joints depth-first; MOTION columns follow that order
    stack = [roots[0]]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    cols: list[np.ndarray] = []
    for j in order:
        chans = channels[j]
        seq = "".join(c[0] for c in chans if c.endswith("rotation"))
        if len(seq) not in (0, 3):
            raise ValueError(f"joint {src.joint_names[j]!r}: the writer needs 0 or 3 rotation channels")
        eul = None
        if seq:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # gimbal lock: still a valid angle triple
                eul = Rotation.from_matrix(src.local_rot[:, j]).as_euler(seq, degrees=True)
        t = src.translations.get(j, np.broadcast_to(src.offsets[j], (n, 3)))
        k = 0
        for c in chans:
            if c.endswith("rotation"):
                cols.append(eul[:, k])
                k += 1
            else:
                cols.append(t[:, "XYZ".index(c[0])])
    data = np.stack(cols, axis=1) if cols else np.zeros((n, 0))
    fmt = f"{{:.{precision}g}}"
    out: list[str] = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        ind = "  " * depth
        kw = "ROOT" if src.parents[j] < 0 else "JOINT"
        out.append(f"{ind}{kw} {src.joint_names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}  OFFSET " + " ".join(fmt.format(v) for v in src.offsets[j]))
        out.append(f"{ind}  CHANNELS {len(channels[j])}" + "".join(" " + c for c in channels[j]))
        for c in children[j]:
            emit(c, depth + 1)
        if not children[j] or j in src.end_sites:
            site = src.end_sites.get(j, np.zeros(3))
            out.append(f"{ind}  End Site")
            out.append(f"{ind}  {{")
            out.append(f"{ind}    OFFSET " + " ".join(fmt.format(v) for v in site))
            out.append(f"{ind}  }}")
        out.append(f"{ind}}}")

    emit(roots[0], 0)
    out.append("MOTION")
    out.append(f"Frames: {n}")
    out.append(f"Frame Time: {src.frame_time:.10g}")
    with open_text_for_write(path) as fh:
        fh.write("\n".join(out) + "\n")
        for row in data:
            fh.write(" ".join(fmt.format(v) for v in row) + "\n")

