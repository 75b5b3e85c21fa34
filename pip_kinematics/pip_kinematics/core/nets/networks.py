"""The PIP kinematics RNN stack: P_L, P_A, R_A, V_A, C_F and the learned initialisers (docs/kinematics.md).

Data flow (one frame or a whole sequence, causal, unidirectional)::

    x (72) ─► P_L ─► p_leaf (15) ─┐
    [p_leaf, x] (87) ─► P_A ─► p_all (69) ─┬─► R_A ─► 15 root-relative global rotations, 6D (90)
                                           ├─► V_A ─► 24 joint velocities, root frame, / vel_scale (72)
                                           └─► C_F ─► 2 foot-contact logits (left, right)

Input ``x`` (docs/kinematics.md#network-input, built by ``network_io.network_input``, numpy or torch):
the 5 leaf accelerations relative to the pelvis IMU and rotated into its frame, the pelvis acceleration in the
pelvis frame (m/s^2, NO scaling: PIP, not TransPose), then the 5 leaf orientations relative to the pelvis and the
pelvis orientation in world, each 3x3 flattened row-major. World is REP 103 (x forward, y left, z up).

Every RNN block: Linear(in -> H) + ReLU, Dropout(0.4), 2-layer LSTM of width H with dropout 0.4 between the
layers, Linear(H -> out). P_L and V_A have a learned initialiser (FCN d -> 256 -> 512 -> 2 * layers * H, ReLU
between) that maps the first frame's label (leaf positions, metres, root frame; velocities, root frame, m/s / 3)
to the LSTM's initial (h, c); the others start from zero state. Sizes at the defaults: 5 800 184 parameters
(23.2 MB fp32).

Choices where the original code and paper disagree (docs/kinematics.md#network-stack):

* Output sizes 69 (joints 1..23, root-relative so the root row is always zero) and 90 (the 15 reduced joints;
  ignored joints are identity by construction) as in the code, not 3J / 6J of the paper: the other rows carry no
  information and would only add constant targets.
* C_F has H = 64 (code) rather than 256 (paper): it matches the released weights' 5.8 M parameter total our
  latency budget is based on, and a 2-output contact classifier does not need the width.
* C_F emits logits (code), trained with BCE-with-logits (numerically stable); the stack applies the sigmoid in
  its post-processing, so everything downstream sees probabilities (paper).
* The "head" leaf is SMPL joint 12 (neck), as in the code (``skeleton.LEAF_JOINTS``).
* The learned initialisation is used online too (paper and the author's advice), unlike the released live demo
  which starts from zero state.
* The 1024 FCN outputs are read as (2 [h, c], layers, H) (docs/kinematics.md#learned-initialisation).

Post-processing (:meth:`KinematicsStack.postprocess`): the 15 decoded 6D rotations are placed into a 24-joint
array of root-relative global rotations (others identity), converted to local rotations by inverse kinematics
(R_local(j) = R_global(parent)^T R_global(j), :func:`skeleton.global_to_local`, here vectorised), ignored joints
forced to identity and the root replaced by the pelvis IMU orientation R_root read from ``x``. Velocities:
v_world = R_root · v_out · vel_scale (m/s). Joint positions: the 69 P_A outputs with a zero root row, root frame,
and rotated by R_root into world axes (still root-relative).

Weights file (:func:`save_weights` / :func:`load_weights`): one ``torch.save`` dict with only tensors, ints,
floats, strings, lists and dicts, so ``torch.load(path, weights_only=True)`` reads it::

    {"format": "pip_ros2.kinematics_weights", "version": 1,
     "config": {hidden, contact_hidden, num_layers, dropout, init_widths, vel_scale},
     "metadata": {...training info...}, "state_dict": {...}}
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from typing import Dict, Optional, Tuple

import torch
from torch import Tensor, nn

from pip_kinematics.core.nets.network_io import INPUT_DIM  # 72
from pip_kinematics.core.body.rotations import torch_sixd_to_matrix
from pip_kinematics.core.body.skeleton import IGNORED_JOINTS, LEAF_JOINTS, NUM_JOINTS, PARENTS, REDUCED_JOINTS

__all__ = [
    "NET_NAMES", "INPUT_DIM", "StackConfig", "RNNBlock", "KinematicsStack",
    "reduced_global_to_local", "save_weights", "load_weights", "load_stack", "WeightsFileError",
    "WEIGHTS_FORMAT", "WEIGHTS_VERSION", "count_parameters",
]

NUM_LEAF = len(LEAF_JOINTS)          # 5
NUM_REDUCED = len(REDUCED_JOINTS)    # 15
LEAF_DIM = 3 * NUM_LEAF              # 15
JOINT_DIM = 3 * (NUM_JOINTS - 1)     # 69
SIXD_DIM = 6 * NUM_REDUCED           # 90
VEL_DIM = 3 * NUM_JOINTS             # 72
CONTACT_DIM = 2

#: Network names in data-flow order: P_L, P_A, R_A, V_A, C_F.
NET_NAMES: Tuple[str, ...] = ("pl", "pa", "ra", "va", "cf")
PAPER_NAMES: Dict[str, str] = {"pl": "P_L", "pa": "P_A", "ra": "R_A", "va": "V_A", "cf": "C_F"}

WEIGHTS_FORMAT = "pip_ros2.kinematics_weights"
WEIGHTS_VERSION = 1

State = Tuple[Tensor, Tensor]


@dataclass(frozen=True)
class NetSpec:
    """Shape of one RNN block: input/output sizes, LSTM width, learned-initialiser input size (0: none)."""

    n_in: int
    n_out: int
    hidden: int
    init_dim: int = 0


@dataclass(frozen=True)
class StackConfig:
    """Hyper-parameters of the stack (defaults = PIP). Tests shrink ``hidden``/``contact_hidden``/``init_widths``."""

    hidden: int = 256
    contact_hidden: int = 64
    num_layers: int = 2
    dropout: float = 0.4
    init_widths: Tuple[int, int] = (256, 512)
    vel_scale: float = 3.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "init_widths", tuple(int(w) for w in self.init_widths))
        if self.hidden < 1 or self.contact_hidden < 1:
            raise ValueError(f"hidden sizes must be >= 1, got {self.hidden}, {self.contact_hidden}")
        if self.num_layers < 1:
            raise ValueError(f"num_layers must be >= 1, got {self.num_layers}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if len(self.init_widths) != 2 or min(self.init_widths) < 1:
            raise ValueError(f"init_widths must be two positive widths, got {self.init_widths}")
        if not (math.isfinite(self.vel_scale) and self.vel_scale > 0):
            raise ValueError(f"vel_scale must be positive, got {self.vel_scale}")

    def specs(self) -> Dict[str, NetSpec]:
        h, hc = self.hidden, self.contact_hidden
        return {
            "pl": NetSpec(INPUT_DIM, LEAF_DIM, h, LEAF_DIM),
            "pa": NetSpec(LEAF_DIM + INPUT_DIM, JOINT_DIM, h),
            "ra": NetSpec(JOINT_DIM + INPUT_DIM, SIXD_DIM, h),
            "va": NetSpec(JOINT_DIM + INPUT_DIM, VEL_DIM, h, VEL_DIM),
            "cf": NetSpec(JOINT_DIM + INPUT_DIM, CONTACT_DIM, hc),
        }

    def to_dict(self) -> dict:
        d = asdict(self)
        d["init_widths"] = list(self.init_widths)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "StackConfig":
        known = {"hidden", "contact_hidden", "num_layers", "dropout", "init_widths", "vel_scale"}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown stack config keys {sorted(unknown)}")
        return cls(**{k: (tuple(v) if k == "init_widths" else v) for k, v in d.items()})


class RNNBlock(nn.Module):
    """Linear(in -> H) + ReLU, Dropout, L-layer LSTM(H) with dropout between layers, Linear(H -> out).

    With ``init_dim`` > 0 an FCN (init_dim -> w0 -> w1 -> 2 * L * H, ReLU between) gives the initial (h, c)
    from a first-frame label; otherwise the initial state is zero.
    """

    def __init__(self, spec: NetSpec, num_layers: int = 2, dropout: float = 0.4,
                 init_widths: Tuple[int, int] = (256, 512)):
        super().__init__()
        self.spec = spec
        self.num_layers = num_layers
        self.hidden = spec.hidden
        self.linear_in = nn.Linear(spec.n_in, spec.hidden)
        self.dropout = nn.Dropout(dropout)
        self.lstm = nn.LSTM(spec.hidden, spec.hidden, num_layers, batch_first=True,
                            dropout=dropout if num_layers > 1 else 0.0)
        self.linear_out = nn.Linear(spec.hidden, spec.n_out)
        if spec.init_dim > 0:
            w0, w1 = init_widths
            self.init_net: Optional[nn.Module] = nn.Sequential(
                nn.Linear(spec.init_dim, w0), nn.ReLU(), nn.Linear(w0, w1), nn.ReLU(),
                nn.Linear(w1, 2 * num_layers * spec.hidden))
        else:
            self.init_net = None

    def initial_state(self, init_input: Optional[Tensor], batch: int, like: Tensor) -> State:
        """(h0, c0), each (layers, batch, H): from the FCN when it exists and ``init_input`` (B, init_dim) is given."""
        if self.init_net is not None and init_input is not None:
            s = self.init_net(init_input.to(like.dtype)).view(-1, 2, self.num_layers, self.hidden)
            s = s.permute(1, 2, 0, 3)
            return s[0].contiguous(), s[1].contiguous()
        z = like.new_zeros(self.num_layers, batch, self.hidden)
        return z, z.clone()

    def forward(self, x: Tensor, state: Optional[State] = None) -> Tuple[Tensor, State]:
        """``x`` (B, T, n_in) -> (y (B, T, n_out), final (h, c)). ``state`` None means zero state."""
        z = self.dropout(torch.relu(self.linear_in(x)))
        z, new_state = self.lstm(z, state)
        return self.linear_out(z), new_state


# --- post-processing (pure tensor functions) -------------------------------------------------------

_PARENT_INDEX = torch.tensor([max(p, 0) for p in PARENTS], dtype=torch.long)
_REDUCED_INDEX = torch.tensor(REDUCED_JOINTS, dtype=torch.long)
_IDENTITY_MASK = torch.zeros(NUM_JOINTS, 1, 1, dtype=torch.bool)
_IDENTITY_MASK[list(IGNORED_JOINTS)] = True


def reduced_global_to_local(reduced_rot: Tensor, root_rot: Tensor) -> Tensor:
    """15 root-relative global rotations (..., 15, 3, 3) + root orientation (..., 3, 3) -> local (..., 24, 3, 3).

    Root/ignored global entries are identity; IK R_local(j) = R_global(parent)^T R_global(j) (vectorised
    :func:`skeleton.global_to_local`); ignored joints' local rotations identity; root local = ``root_rot``.
    """
    lead = reduced_rot.shape[:-3]
    eye = torch.eye(3, dtype=reduced_rot.dtype, device=reduced_rot.device)
    glob = eye.expand(lead + (NUM_JOINTS, 3, 3)).clone()
    glob[..., _REDUCED_INDEX.to(reduced_rot.device), :, :] = reduced_rot
    parent = glob[..., _PARENT_INDEX.to(reduced_rot.device), :, :]
    local = parent.transpose(-1, -2) @ glob
    local = torch.where(_IDENTITY_MASK.to(reduced_rot.device), eye, local)
    return torch.cat([root_rot.unsqueeze(-3), local[..., 1:, :, :]], dim=-3)


# --- the stack -------------------------------------------------------------------------------------

class KinematicsStack(nn.Module):
    """The five networks of PIP's kinematics module and their post-processing.

    ``forward_sequence`` runs whole sequences (training, offline processing, evaluation); the online estimator
    (``estimator.KinematicsEstimator``) carries the returned states from frame to frame.
    """

    def __init__(self, config: StackConfig = StackConfig()):
        super().__init__()
        self.config = config
        specs = config.specs()
        self.nets = nn.ModuleDict({
            name: RNNBlock(specs[name], config.num_layers, config.dropout, config.init_widths) for name in NET_NAMES
        })

    def __getitem__(self, name: str) -> RNNBlock:
        return self.nets[name]

    def initial_states(self, init_leaf: Optional[Tensor], init_vel: Optional[Tensor], batch: int,
                       like: Tensor) -> Dict[str, State]:
        """States at frame 0: I_PL(init_leaf (B, 15), metres, root frame), I_VA(init_vel (B, 72), root frame,
        m/s / vel_scale), zero for P_A, R_A, C_F. ``None`` for an init input means zero state for that net."""
        seeds = {"pl": init_leaf, "va": init_vel}
        return {n: self.nets[n].initial_state(seeds.get(n), batch, like) for n in NET_NAMES}

    def forward_sequence(self, x: Tensor, init_leaf: Optional[Tensor] = None, init_vel: Optional[Tensor] = None,
                         state: Optional[Dict[str, State]] = None, postprocess: bool = True
                         ) -> Tuple[Dict[str, Tensor], Dict[str, State]]:
        """Run the stack over ``x`` (B, T, 72).

        Starts from ``state`` when given (continuing a sequence), else from the learned initialisation with
        ``init_leaf`` (B, 15) and ``init_vel`` (B, 72) (see :meth:`initial_states`). Returns (outputs, final
        states); outputs hold the raw network outputs ``leaf`` (B, T, 15), ``joints`` (B, T, 69), ``sixd`` (B, T,
        90), ``velocity`` (B, T, 72; root frame / vel_scale), ``contact_logits`` (B, T, 2) and, with
        ``postprocess``, the physical quantities of :meth:`postprocess`.
        """
        if x.dim() != 3 or x.shape[-1] != INPUT_DIM:
            raise ValueError(f"x must be (B, T, {INPUT_DIM}), got {tuple(x.shape)}")
        if state is None:
            state = self.initial_states(init_leaf, init_vel, x.shape[0], x)
        new: Dict[str, State] = {}
        leaf, new["pl"] = self.nets["pl"](x, state["pl"])
        joints, new["pa"] = self.nets["pa"](torch.cat([leaf, x], -1), state["pa"])
        px = torch.cat([joints, x], -1)
        sixd, new["ra"] = self.nets["ra"](px, state["ra"])
        vel, new["va"] = self.nets["va"](px, state["va"])
        logits, new["cf"] = self.nets["cf"](px, state["cf"])
        out = {"leaf": leaf, "joints": joints, "sixd": sixd, "velocity": vel, "contact_logits": logits}
        if postprocess:
            out.update(self.postprocess(x, out))
        return out, new

    def postprocess(self, x: Tensor, raw: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """Physical outputs from the raw ones (any leading shape ``...``, matching ``x`` (..., 72)).

        * ``root_rotation`` (..., 3, 3): pelvis IMU orientation in world, taken from ``x``;
        * ``local_rot`` (..., 24, 3, 3): local joint rotations (root = ``root_rotation``);
        * ``joint_velocity`` (..., 24, 3): world frame, m/s (R_root · v_out · vel_scale);
        * ``velocity_root`` (..., 24, 3): root frame, m/s;
        * ``joint_position_root`` (..., 24, 3): root-relative positions in the root frame (m), row 0 zero;
        * ``joint_position`` (..., 24, 3): the same, rotated into world axes (still root-relative);
        * ``leaf_position`` (..., 5, 3): P_L's leaf joints (``skeleton.LEAF_JOINTS``), root frame (m);
        * ``contact_probability`` (..., 2): sigmoid of C_F's logits (left, right foot).
        """
        lead = x.shape[:-1]
        r_root = x[..., 63:72].reshape(lead + (3, 3))
        rot = torch_sixd_to_matrix(raw["sixd"].reshape(lead + (NUM_REDUCED, 6)))
        local = reduced_global_to_local(rot, r_root)
        v_root = raw["velocity"].reshape(lead + (NUM_JOINTS, 3)) * self.config.vel_scale
        p_root = torch.cat([raw["joints"].new_zeros(lead + (1, 3)), raw["joints"].reshape(lead + (NUM_JOINTS - 1, 3))],
                           dim=-2)
        rt = r_root.transpose(-1, -2)
        return {
            "root_rotation": r_root,
            "local_rot": local,
            "joint_velocity": v_root @ rt,
            "velocity_root": v_root,
            "joint_position_root": p_root,
            "joint_position": p_root @ rt,
            "leaf_position": raw["leaf"].reshape(lead + (NUM_LEAF, 3)),
            "contact_probability": torch.sigmoid(raw["contact_logits"]),
        }


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# --- weights file ----------------------------------------------------------------------------------

class WeightsFileError(ValueError):
    """A weights file that is not a kinematics weights file of this version, or does not match its config."""


def _check_plain(obj, path: str = "metadata") -> None:
    """Metadata may hold only str/int/float/bool/None and lists/dicts of them (weights_only-safe)."""
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _check_plain(v, f"{path}[{i}]")
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, str):
                raise TypeError(f"{path}: keys must be strings, got {type(k).__name__}")
            _check_plain(v, f"{path}.{k}")
        return
    raise TypeError(f"{path}: {type(obj).__name__} is not allowed in a weights file (plain data only)")


def _plain(obj):
    if isinstance(obj, tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, list):
        return [_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    return obj


def save_weights(stack: KinematicsStack, path: str | os.PathLike, metadata: Optional[dict] = None) -> None:
    """Write the stack's weights (fp32, CPU) with its config and ``metadata`` (plain data) to ``path``, atomically."""
    metadata = _plain(dict(metadata or {}))
    _check_plain(metadata)
    state = {k: v.detach().to("cpu", torch.float32).clone() for k, v in stack.state_dict().items()}
    payload = {"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "config": stack.config.to_dict(),
               "metadata": metadata, "state_dict": state}
    path = os.fspath(path)
    tmp = f"{path}.tmp{os.getpid()}"
    torch.save(payload, tmp)
    os.replace(tmp, path)


#: Largest weights file read (bytes, on disk and as the sum of its zip members): the shipped stack is ~20 MB.
MAX_WEIGHTS_BYTES = 256 * 2**20


def _open_weights(path: str):
    """A handle of a regular zip-format ``torch.save`` file whose members are stored (not deflated) and fit in
    :data:`MAX_WEIGHTS_BYTES`: what torch reads is then bounded by the file itself (no decompression bomb; the
    legacy non-zip format, which allocates storages of a size the file declares, is refused)."""
    import zipfile

    from pip_kinematics.core.safe_files import FileRefused, open_regular

    try:
        fh = open_regular(path, max_bytes=MAX_WEIGHTS_BYTES, what="weights file")
    except FileRefused as exc:
        raise WeightsFileError(str(exc)) from None
    try:
        st = os.fstat(fh.fileno())
        if fh.read(4) != b"PK\x03\x04":
            raise WeightsFileError(f"{path}: not a weights file (not torch.save's zip format)")
        fh.seek(0)
        try:
            with zipfile.ZipFile(fh) as zf:
                infos = zf.infolist()
        except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError) as exc:
            raise WeightsFileError(f"{path}: not a readable weights file (BadZipFile: {exc})") from None
        if any(i.compress_type != zipfile.ZIP_STORED for i in infos) or sum(i.file_size for i in infos) > st.st_size:
            raise WeightsFileError(f"{path}: not a weights file (compressed or oversized zip members)")
        fh.seek(0)
        return fh
    except BaseException:
        fh.close()
        raise


def load_weights(path: str | os.PathLike) -> Tuple[StackConfig, Dict[str, Tensor], dict]:
    """Read and validate a weights file -> (config, state_dict, metadata). Raises :class:`WeightsFileError` (and
    FileNotFoundError for a missing file)."""
    path = os.fspath(path)
    try:
        fh = _open_weights(path)
    except (FileNotFoundError, WeightsFileError):
        raise
    except OSError as exc:
        raise WeightsFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        with fh:
            payload = torch.load(fh, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors, truncated files, non-plain objects
        raise WeightsFileError(f"{path}: not a readable weights file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        raise WeightsFileError(f"{path}: not a kinematics weights file (format must be {WEIGHTS_FORMAT!r})")
    if payload.get("version") != WEIGHTS_VERSION:
        raise WeightsFileError(f"{path}: weights file version {payload.get('version')!r}, expected {WEIGHTS_VERSION}")
    for key, typ in (("config", dict), ("metadata", dict), ("state_dict", dict)):
        if not isinstance(payload.get(key), typ):
            raise WeightsFileError(f"{path}: missing or malformed {key!r}")
    try:
        config = StackConfig.from_dict(payload["config"])
    except (TypeError, ValueError) as exc:
        raise WeightsFileError(f"{path}: invalid config: {exc}") from exc
    state = payload["state_dict"]
    if not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise WeightsFileError(f"{path}: state_dict holds non-tensor entries")
    _check_state(KinematicsStack(config), state, path)
    return config, state, payload["metadata"]


def _check_state(stack: KinematicsStack, state: Dict[str, Tensor], path: str) -> None:
    expected = stack.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise WeightsFileError(f"{path}: state_dict does not match the config: missing {missing[:5]}"
                               f"{'...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}")
    for k, v in expected.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise WeightsFileError(f"{path}: {k} has shape {tuple(state[k].shape)}, expected {tuple(v.shape)}")
        if not torch.isfinite(state[k]).all():
            raise WeightsFileError(f"{path}: {k} has non-finite values")


def load_stack(path: str | os.PathLike, dtype: torch.dtype = torch.float32, device: str = "cpu"
               ) -> Tuple[KinematicsStack, dict]:
    """A :class:`KinematicsStack` in eval mode with the weights of ``path`` -> (stack, metadata)."""
    config, state, metadata = load_weights(path)
    stack = KinematicsStack(config)
    stack.load_state_dict(state, strict=True)
    return stack.to(device=device, dtype=dtype).eval(), metadata
