"""Writers of small files in the licence-restricted datasets' real formats (DIP-IMU, TotalCapture, AMASS, SMPL).

The real files are not available here, so the tests fabricate them with the same structure:

* :func:`write_py2_pickle`: a pickle as Python 2's ``cPickle.dump(obj, f, 2)`` writes it: protocol 2, byte strings
  as ``SHORT_BINSTRING``/``BINSTRING`` (Python 2 ``str``; dict keys too), globals spelled with Python 2 module
  names (``numpy.core.multiarray._reconstruct``, ``__builtin__.set``, ``copy_reg``, ``posix.system``); numpy
  arrays as ``_reconstruct(ndarray, (0,), 'b')`` + ``BUILD (1, shape, dtype, fortran, rawbytes)``.
* :func:`fake_chumpy`: a context manager that registers a tiny ``chumpy.ch.Ch`` class in ``sys.modules`` (only
  while writing) so SMPL ``.pkl`` fixtures hold chumpy objects like the original model files.
* DIP / TotalCapture / AMASS / SMPL fixture writers built from a :class:`MotionSequence` (so the expected
  ground truth is known exactly), converting OUR frames back into the datasets' SMPL conventions.
"""
from __future__ import annotations

import contextlib
import io
import pickle
import sys
import types
from pathlib import Path
from types import FunctionType

import numpy as np
import scipy.sparse

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.data.motion import MotionSequence
from pip_kinematics.core.body.skeleton import NUM_JOINTS, PARENTS, Skeleton, tpose

C = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

_GLOBAL_NAMES = {
    "_reconstruct": ("numpy.core.multiarray", "_reconstruct"),
    "scalar": ("numpy.core.multiarray", "scalar"),
}
_MODULE_PY2 = {"builtins": "__builtin__", "copyreg": "copy_reg", "scipy.sparse._csc": "scipy.sparse.csc",
               "os": "posix"}


class _Py2Pickler(pickle._Pickler):  # the pure-Python pickler, so opcodes can be chosen
    dispatch = pickle._Pickler.dispatch.copy()

    def save_py2_str(self, obj):
        data = obj if isinstance(obj, bytes) else obj.encode("latin1")
        n = len(data)
        if n < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([n]) + data)
        else:
            self.write(pickle.BINSTRING + n.to_bytes(4, "little") + data)
        self.memoize(obj)

    dispatch[bytes] = save_py2_str
    dispatch[str] = save_py2_str

    def save_global(self, obj, name=None):
        name = name or getattr(obj, "__qualname__", None) or obj.__name__
        module = getattr(obj, "__module__", None) or pickle.whichmodule(obj, name)
        if name in _GLOBAL_NAMES and module.startswith("numpy"):
            module, name = _GLOBAL_NAMES[name]
        elif obj is np.ndarray or obj is np.dtype:
            module = "numpy"
        module = _MODULE_PY2.get(module, module)
        self.write(pickle.GLOBAL + module.encode() + b"\n" + name.encode() + b"\n")
        self.memoize(obj)

    def _save_global_dispatch(self, obj):
        self.save_global(obj)

    dispatch[FunctionType] = _save_global_dispatch
    dispatch[type] = _save_global_dispatch


def py2_pickle_bytes(obj) -> bytes:
    buf = io.BytesIO()
    _Py2Pickler(buf, protocol=2).dump(obj)
    return buf.getvalue()


def write_py2_pickle(path: str | Path, obj) -> Path:
    path = Path(path)
    path.write_bytes(py2_pickle_bytes(obj))
    return path


class _Evil:
    """Reduces to ``os.system(command)`` -- what a malicious pickle does."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        import os

        return (os.system, (self.command,))


def malicious_pickle_bytes(command: str = "touch /tmp/pip_pwned") -> bytes:
    return py2_pickle_bytes({"imu_acc": _Evil(command)})


@contextlib.contextmanager
def fake_chumpy():
    """Register a stand-in ``chumpy`` / ``chumpy.ch`` with a ``Ch`` class while writing fixtures; yields Ch."""
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    pkg = types.ModuleType("chumpy")
    mod = types.ModuleType("chumpy.ch")

    class Ch:  # state like chumpy's: __dict__ minus the weakref caches
        def __init__(self, x):
            self.x = np.asarray(x, dtype=np.float64)
            self._dirty_vars = {"x"}
            self._depends_on_deps = {}
            self.dterms = ("x",)
            self.terms = ()

        def __getstate__(self):
            return dict(self.__dict__)

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    mod.Ch = Ch
    pkg.ch = mod
    pkg.Ch = Ch
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = pkg, mod
    try:
        yield Ch
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


# --- motion <-> SMPL conventions -------------------------------------------------------------------

def demo_motion(num_frames: int = 90, *, height_m: float = 1.75, seed: int = 0, walk: bool = True) -> MotionSequence:
    """A smooth synthetic take on our skeleton facing +x at frame 0 (arm/leg swings, slow turn, forward walk)."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames) / 60.0
    sk = Skeleton(height_m)
    local = tpose((num_frames,))
    amp = rng.uniform(0.2, 0.5, NUM_JOINTS)
    phase = rng.uniform(0, 2 * np.pi, NUM_JOINTS)
    axis = rng.normal(size=(NUM_JOINTS, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    for j in range(1, NUM_JOINTS):
        if j in (10, 11, 22, 23):
            continue
        ang = amp[j] * np.sin(2 * np.pi * 0.8 * t + phase[j]) - amp[j] * np.sin(phase[j])
        local[:, j] = rot.axis_angle_to_matrix(ang[:, None] * axis[j])
    local[:, 0] = rot.rot_z(0.5 * t) @ rot.rot_y(0.1 * np.sin(2 * np.pi * t))
    tr = np.zeros((num_frames, 3))
    if walk:
        tr[:, 0] = 0.8 * t + 0.05 * np.sin(3 * t)
        tr[:, 1] = 0.1 * t**2
    tr[:, 2] = sk.pelvis_height + 0.03 * np.sin(2 * np.pi * 1.6 * t)
    return MotionSequence("demo", local, tr, sk)


def motion_to_smpl_pose(seq: MotionSequence, world: np.ndarray) -> np.ndarray:
    """Our local rotations -> SMPL axis-angle (N, 72) in a dataset world W (inverse of smpl_pose_to_local_rot)."""
    r = C.T @ seq.local_rot @ C
    r[:, 0] = world.T @ seq.local_rot[:, 0] @ C
    return rot.matrix_to_axis_angle(r).reshape(seq.num_frames, 72)


def write_dip_pickle(path, seq: MotionSequence, imu_ori_ours: np.ndarray, imu_acc_ours: np.ndarray,
                     *, nan_frames: dict[int, list[int]] | None = None, seed: int = 0):
    """A raw DIP-IMU pickle whose 6 used sensors carry the given bone orientations (N, 6, 3, 3) and free
    accelerations (N, 6, 3) (our world), the other 11 sensors random; ``nan_frames`` {sensor column: [frames]}
    are set to NaN (both arrays)."""
    rng = np.random.default_rng(seed)
    n = seq.num_frames
    ori = rot.axis_angle_to_matrix(rng.normal(size=(n, 17, 3)))
    acc = rng.normal(size=(n, 17, 3))
    sensors = [7, 8, 11, 12, 0, 2]
    ori[:, sensors] = C.T @ imu_ori_ours @ C          # W^T R' C with W = C
    acc[:, sensors] = imu_acc_ours @ C                # W^T a' (row vectors)
    for s, frames in (nan_frames or {}).items():
        acc[frames, s] = np.nan
        ori[frames, s] = np.nan
    d = {"imu_acc": acc, "imu_ori": ori, "gt": motion_to_smpl_pose(seq, C), "sop": np.zeros((n, 72)),
         "sip": np.zeros((n, 72))}
    return write_py2_pickle(path, d)


def write_tc_pickle(path, seq: MotionSequence, imu_ori_ours: np.ndarray, imu_acc_ours: np.ndarray):
    """A DIP-fitted TotalCapture pickle (ori, acc in the file's sensor order, gt)."""
    order = [2, 3, 0, 1, 4, 5]
    n = seq.num_frames
    ori = np.empty((n, 6, 3, 3))
    acc = np.empty((n, 6, 3))
    ori[:, order] = C.T @ imu_ori_ours @ C
    acc[:, order] = imu_acc_ours @ C
    return write_py2_pickle(path, {"ori": ori, "acc": acc, "gt": motion_to_smpl_pose(seq, C)})


VICON_JOINTS = ("Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head", "LeftFoot", "RightFoot")


def write_gt_skel(path, seq: MotionSequence, offset_in=(10.0, 35.0, -20.0), sep="\t"):
    """An official-style ``gt_skel_gbl_pos.txt``: header of joint names, then x y z (inches) per joint; the
    Spine column carries the take's root path (DIP world: x and z negated), the others noise."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rel = (seq.root_translation - seq.root_translation[0]) @ C      # our world -> DIP world (W^T t)
    spine = rel * np.array([-1.0, 1.0, -1.0]) / 0.0254 + np.asarray(offset_in)
    rng = np.random.default_rng(1)
    lines = [sep.join(VICON_JOINTS)]
    for k in range(seq.num_frames):
        groups = []
        for name in VICON_JOINTS:
            v = spine[k] if name == "Spine" else rng.normal(size=3) * 10
            groups.append(" ".join(f"{x:.10f}" for x in v))
        lines.append(sep.join(groups) + sep)
    path.write_text("\n".join(lines) + "\n")
    return path


# --- SMPL model and AMASS --------------------------------------------------------------------------

def fake_smpl_arrays(height_m: float = 1.6, num_betas: int = 10, seed: int = 0) -> dict[str, np.ndarray]:
    """A tiny SMPL-like model: 2 vertices around each joint of our skeleton at ``height_m`` (SMPL axes, pelvis at
    y = -0.2 like SMPL), two sole vertices under the feet, a dense J_regressor averaging the joint's vertex pair,
    random shape directions without a vertical component."""
    rng = np.random.default_rng(seed)
    sk = Skeleton(height_m)
    joints = (sk.rest_positions - sk.rest_positions[0]) @ C + np.array([0.0, -0.2, 0.0])   # C^T p, row vectors
    sole_y = -0.2 - sk.pelvis_height
    verts, jreg = [], np.zeros((NUM_JOINTS, 2 * NUM_JOINTS + 2))
    for j in range(NUM_JOINTS):
        d = rng.normal(scale=0.01, size=3)
        verts += [joints[j] + d, joints[j] - d]
        jreg[j, 2 * j:2 * j + 2] = 0.5
    verts += [np.array([0.1, sole_y, 0.05]), np.array([-0.1, sole_y, 0.05])]
    v = np.array(verts)
    shapedirs = rng.normal(scale=0.01, size=(len(v), 3, num_betas))
    shapedirs[:, 1] = 0.0   # no vertical change: the leg length does not depend on betas
    kintree = np.array([[4294967295] + list(PARENTS[1:]), list(range(24))], dtype=np.int64)
    return {"v_template": v, "shapedirs": shapedirs, "J_regressor": jreg, "kintree_table": kintree,
            "weights": np.full((len(v), 24), 1 / 24), "f": np.array([[0, 1, 2]], dtype=np.int64),
            "posedirs": np.zeros((len(v), 3, 207))}


def write_smpl_npz(path, arrays: dict[str, np.ndarray]) -> Path:
    np.savez(path, **arrays)
    return Path(path)


def write_smpl_pkl(path, arrays: dict[str, np.ndarray]) -> Path:
    """The original SMPL ``.pkl`` layout: chumpy arrays, a scipy.sparse csc J_regressor, plain strings."""
    with fake_chumpy() as Ch:
        d = {
            "v_template": Ch(arrays["v_template"]),
            "shapedirs": Ch(arrays["shapedirs"]),
            "J_regressor": scipy.sparse.csc_matrix(arrays["J_regressor"]),
            "J": Ch(arrays["J_regressor"] @ arrays["v_template"]),
            "weights": Ch(arrays["weights"]),
            "posedirs": Ch(arrays["posedirs"]),
            "kintree_table": arrays["kintree_table"],
            "f": arrays["f"].astype(np.uint32),
            "bs_type": "lrotmin",
            "bs_style": "lbs",
        }
        return write_py2_pickle(path, d)


def motion_to_amass(seq: MotionSequence, smpl_arrays: dict, betas: np.ndarray, fps: float = 120.0,
                    yaw: float = 0.7, shift=(1.5, -2.0, 0.0)) -> dict[str, np.ndarray]:
    """AMASS arrays of ``seq`` (60 Hz) at ``fps`` (120: frames duplicated by linear interpolation), turned by
    ``yaw`` about z and shifted, on the fake SMPL model: pelvis = (trans + J_0) scaled by 1/ratio."""
    from pip_kinematics.core.data.smpl import SmplModel, hip_to_ankle

    model = SmplModel(smpl_arrays["v_template"], smpl_arrays["shapedirs"], smpl_arrays["J_regressor"])
    ratio = hip_to_ankle(seq.skeleton.rest_positions) / model.hip_to_ankle(betas)
    rz = rot.rot_z(yaw)
    local = seq.local_rot.copy()
    local[:, 0] = rz @ local[:, 0]
    pelvis = seq.root_translation @ rz.T / ratio + np.asarray(shift)
    if fps == 120.0:   # insert midpoints (slerp) so that subsampling by 2 gives seq back
        from scipy.spatial.transform import Rotation, Slerp
        n = seq.num_frames
        t = np.arange(n)
        t2 = np.arange(2 * n - 1) / 2.0
        local = np.stack([Slerp(t, Rotation.from_matrix(local[:, j]))(t2).as_matrix() for j in range(24)], 1)
        pelvis = np.stack([np.interp(t2, t, pelvis[:, k]) for k in range(3)], 1)
    r = C.T @ local @ C
    r[:, 0] = local[:, 0] @ C                      # W = I: R_root = W^T R' C
    aa = rot.matrix_to_axis_angle(r)               # (N, 24, 3)
    n2 = len(aa)
    poses = np.zeros((n2, 52, 3))
    poses[:, :22] = aa[:, :22]
    poses[:, 22] = aa[:, 22]
    poses[:, 37] = aa[:, 23]
    poses[:, 23:37] = 0.3     # other finger joints: ignored by the loader
    poses[:, 38:] = -0.3
    joints = model.rest_joints(betas)
    trans = pelvis - joints[0]
    return {"poses": poses.reshape(n2, 156), "trans": trans, "betas": np.asarray(betas, dtype=np.float64),
            "mocap_framerate": np.array(fps), "gender": np.array("male"), "dmpls": np.zeros((n2, 8))}

