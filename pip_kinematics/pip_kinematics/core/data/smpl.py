"""SMPL conventions shared by the DIP-IMU, TotalCapture and AMASS loaders (docs/frames.md#dataset-conventions).

* Joint layout: SMPL's 24 joints in SMPL index order ARE our joints (``skeleton.JOINT_NAMES``), so a pose maps
  joint by joint. SMPL body axes are x left, y up, z forward; ours (REP 103) x forward, y left, z up:
  ``C = [[0,0,1],[1,0,0],[0,1,0]]`` (:data:`C_SMPL`).
* BODY-frame quantities (local joint rotations, rest offsets): ``R' = C R C^T``. WORLD-frame quantities use the
  dataset's world matrix W (DIP-IMU, TotalCapture: y-up, ``W = C``; AMASS: z-up, ``W = I``): root orientation
  ``R_root' = W R_root C^T``, world vectors ``v' = W v``, world orientations of bones (DIP IMU data)
  ``R' = W R C^T``.
* :class:`SmplModel`: the parts of a user-supplied SMPL model file the loaders need (rest joints from
  ``J_regressor @ (v_template + shapedirs @ betas)``, rest-pose hip-to-ankle length for the translation scale),
  read from ``.npz`` or from the original ``.pkl`` (chumpy arrays, sparse J_regressor) through :mod:`safe_pickle`.
* :func:`normalize_take`: the loaders' common finishing step, the same as the BVH/AMC retargeting's: turn the take
  about z so the pelvis faces +x at its first frame (horizontal start at the origin) and put the floor at z = 0.
"""
from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.body.skeleton import NUM_JOINTS, Skeleton, forward_kinematics
from pip_kinematics.core.data import safe_pickle
from pip_kinematics.core.data.errors import MotionFileError

__all__ = ["C_SMPL", "W_Y_UP", "W_Z_UP", "SmplModel", "load_smpl_model", "smpl_pose_to_local_rot",
           "world_orientation_to_ros", "heading_correction", "normalize_take", "floor_height", "hip_to_ankle",
           "read_npz"]

C_SMPL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: World matrix of y-up datasets (DIP-IMU, TotalCapture): same axes as SMPL's body frame.
W_Y_UP = C_SMPL
#: World matrix of z-up datasets (AMASS).
W_Z_UP = np.eye(3)


def smpl_pose_to_local_rot(pose_aa: np.ndarray, world: np.ndarray) -> np.ndarray:
    """SMPL axis-angle poses (N, 72) (rad; joint 0 = global orientation in the dataset world) -> our local
    rotations (N, 24, 3, 3): joints 1..23 ``C R C^T``, root ``W R C^T``."""
    r = rot.axis_angle_to_matrix(np.asarray(pose_aa, dtype=np.float64).reshape(-1, NUM_JOINTS, 3))
    out = C_SMPL @ r @ C_SMPL.T
    out[:, 0] = np.asarray(world) @ r[:, 0] @ C_SMPL.T
    return out


def world_orientation_to_ros(r_world_bone: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Bone orientations in a dataset world with SMPL bone axes (..., 3, 3) -> ours: ``W R C^T``."""
    return np.asarray(world) @ np.asarray(r_world_bone, dtype=np.float64) @ C_SMPL.T


# --- SMPL model file ---------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SmplModel:
    """``v_template`` (V, 3) m, ``shapedirs`` (V, 3, B), ``J_regressor`` (24, V); SMPL axes (x left, y up, z fwd)."""

    v_template: np.ndarray
    shapedirs: np.ndarray
    J_regressor: np.ndarray
    path: str = ""

    def rest_vertices(self, betas: np.ndarray | None = None) -> np.ndarray:
        v = self.v_template.copy()
        if betas is not None and self.shapedirs.shape[2]:
            b = np.asarray(betas, dtype=np.float64).ravel()[: self.shapedirs.shape[2]]
            v = v + self.shapedirs[:, :, : b.size] @ b
        return v

    def rest_joints(self, betas: np.ndarray | None = None) -> np.ndarray:
        """Rest joint positions (24, 3), SMPL axes, m: ``J_regressor @ (v_template + shapedirs @ betas)``."""
        return self.J_regressor @ self.rest_vertices(betas)

    def hip_to_ankle(self, betas: np.ndarray | None = None) -> float:
        """Rest-pose thigh + shank length (m), mean of both sides (the leg length of the translation scale)."""
        return hip_to_ankle(self.rest_joints(betas))


def hip_to_ankle(joints: np.ndarray) -> float:
    """Thigh + shank length (m) of 24 joint positions (SMPL order), mean of both sides."""
    j = np.asarray(joints, dtype=np.float64)
    return float(0.5 * sum(np.linalg.norm(j[k] - j[h]) + np.linalg.norm(j[a] - j[k])
                           for h, k, a in ((1, 4, 7), (2, 5, 8))))


#: Largest ``.npz`` accepted, on disk and as the sum of its arrays' declared sizes (bytes): AMASS takes are a
#: few MB, SMPL model files up to ~400 MB. Member sizes and every array header are checked BEFORE loading, so
#: a zip bomb (a small member inflating to gigabytes, or a header declaring a huge shape) is refused unread.
MAX_NPZ_BYTES = 512 * 2**20


def _check_npz_members(fh, p: str) -> None:
    """Refuse an archive whose members inflate beyond :data:`MAX_NPZ_BYTES` or whose array headers declare more
    data than the member holds (zipfile stops at the declared size and checks the CRC, so this bounds reading)."""
    total = 0
    with zipfile.ZipFile(fh) as zf:
        for info in zf.infolist():
            total += info.file_size
            if total > MAX_NPZ_BYTES:
                raise MotionFileError(p, None, f"members inflate to more than the limit of {MAX_NPZ_BYTES} bytes "
                                               "(a zip bomb or not a motion file)", field=info.filename)
            if not info.filename.endswith(".npy"):
                continue
            with zf.open(info) as m:
                try:
                    version = np.lib.format.read_magic(m)
                    read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                                   else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read_header(m)
                except (ValueError, OSError, EOFError, TypeError, SyntaxError) as exc:
                    raise MotionFileError(p, None, f"malformed array header ({exc})", field=info.filename[:-4]) \
                        from None
            need = int(np.prod(shape, dtype=object)) * dtype.itemsize
            if need > info.file_size:
                raise MotionFileError(p, None, f"array header declares {shape} {dtype} ({need} bytes) but the "
                                               f"member holds {info.file_size} bytes", field=info.filename[:-4])


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` WITHOUT pickle support (object arrays are refused: they would unpickle), a
    regular file of at most :data:`MAX_NPZ_BYTES`, members checked first (:func:`_check_npz_members`)."""
    from pip_kinematics.core.data.source import open_regular

    p = str(path)
    with open_regular(p, max_bytes=MAX_NPZ_BYTES, what=".npz archive") as fh:
        if fh.read(4) != b"PK\x03\x04":
            raise MotionFileError(p, None, "not an .npz archive (no zip signature)")
        fh.seek(0)
        try:
            _check_npz_members(fh, p)
        except MotionFileError:
            raise
        except (OSError, EOFError, ValueError, zipfile.BadZipFile, NotImplementedError) as exc:
            raise MotionFileError(p, None, f"not a readable .npz archive ({exc})") from None
        fh.seek(0)
        return _load_npz(fh, p)


def _load_npz(fh, p: str) -> dict[str, np.ndarray]:
    try:
        with np.load(fh, allow_pickle=False) as z:
            out = {}
            for k in z.files:
                try:
                    out[k] = z[k]
                except ValueError as exc:  # object array -> would need pickle
                    raise MotionFileError(p, None, f"array needs pickle, refused ({exc})", field=k) from None
                except (OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
                    raise MotionFileError(p, None, f"truncated or corrupt array ({exc})", field=k) from None
            return out
    except MotionFileError:
        raise
    except FileNotFoundError as exc:
        raise MotionFileError(p, None, f"cannot read: {exc.strerror or exc}") from None
    except (OSError, EOFError, ValueError, zipfile.BadZipFile, NotImplementedError, AttributeError, TypeError) as exc:
        raise MotionFileError(p, None, f"not a readable .npz archive ({exc})") from None


def _array(d: dict, key: str, path: str, shape_check, what: str) -> np.ndarray:
    if key not in d:
        raise MotionFileError(path, None, f"missing SMPL array {key!r}", field=key)
    try:
        a = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MotionFileError(path, None, f"not a numeric array ({exc})", field=key) from None
    if not shape_check(a.shape):
        raise MotionFileError(path, None, f"expected {what}, got shape {a.shape}", field=key)
    if not np.all(np.isfinite(a)):
        raise MotionFileError(path, None, "non-finite values", field=key)
    return a


def load_smpl_model(path: str | Path) -> SmplModel:
    """Read an SMPL model (``.npz``, or the original ``.pkl`` with chumpy arrays and a sparse J_regressor)."""
    p = str(path)
    if p.endswith(".npz"):
        d = read_npz(p)
    else:
        d = safe_pickle.load(p, smpl=True)
        if not isinstance(d, dict):
            raise MotionFileError(p, None, f"expected a dict of SMPL arrays, got {type(d).__name__}")
    v = _array(d, "v_template", p, lambda s: len(s) == 2 and s[1] == 3 and s[0] >= 1, "(V, 3)")
    nv = v.shape[0]
    jr = _array(d, "J_regressor", p, lambda s: s == (NUM_JOINTS, nv), f"({NUM_JOINTS}, {nv})")
    if "shapedirs" in d:
        sd = _array(d, "shapedirs", p, lambda s: len(s) == 3 and s[:2] == (nv, 3), f"({nv}, 3, B)")
    else:
        sd = np.zeros((nv, 3, 0))
    return SmplModel(v, sd, jr, p)


# --- take normalisation ------------------------------------------------------------------------------

def heading_correction(root_rot0: np.ndarray) -> np.ndarray:
    """Rotation about z (3, 3) that turns a root orientation so the pelvis x axis (forward) points along +x."""
    r = np.asarray(root_rot0, dtype=np.float64)
    return rot.rot_z(-np.arctan2(r[1, 0], r[0, 0]))


def normalize_take(local_rot: np.ndarray, root_translation: np.ndarray, skeleton: Skeleton,
                   *, world_vectors: tuple[np.ndarray, ...] = (), world_rotations: tuple[np.ndarray, ...] = (),
                   floor_percentile: float = 5.0):
    """Face +x at frame 0 and floor at z = 0, as :func:`retarget.retarget` does for BVH/AMC takes.

    Rotates the take about z by H (:func:`heading_correction` of frame 0's root) about the frame-0 pelvis, moves
    the frame-0 pelvis to x = y = 0 and shifts z so the floor (:func:`retarget.estimate_floor`: a low percentile
    of the per-frame lowest sole point) is z = 0. ``world_vectors`` (..., 3) and ``world_rotations``
    (..., 3, 3) (e.g. measured IMU data in the same world) are rotated by H too. Returns
    ``(local_rot, root_translation, vectors, rotations, H)``.
    """
    from pip_kinematics.core.data.retarget import estimate_floor

    local = np.array(local_rot, dtype=np.float64)
    h = heading_correction(local[0, 0])
    local[:, 0] = h @ local[:, 0]
    tr = np.asarray(root_translation, dtype=np.float64)
    tr = (tr - tr[0] * np.array([1.0, 1.0, 0.0])) @ h.T
    glob, pos = forward_kinematics(local, skeleton.offsets, tr)
    tr[:, 2] -= estimate_floor(skeleton, glob, pos, percentile=floor_percentile)
    vecs = tuple(np.asarray(v, dtype=np.float64) @ h.T for v in world_vectors)
    rots = tuple(h @ np.asarray(r, dtype=np.float64) for r in world_rotations)
    return local, tr, vecs, rots, h


def floor_height(seq) -> float:
    """The floor estimate of a :class:`MotionSequence` (0 after :func:`normalize_take`)."""
    from pip_kinematics.core.data.retarget import estimate_floor

    return estimate_floor(seq.skeleton, seq.global_rot, seq.positions)
