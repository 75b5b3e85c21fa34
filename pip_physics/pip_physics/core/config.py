"""Configuration of the physics optimizer: one frozen dataclass per concern, validated in ``__post_init__``.

All fields are plain numbers/strings/bools so the node can declare one ROS parameter per field
(``<group>.<field>``, e.g. ``weights.root_residual``).

Cost weights (``QPWeights``) are the EFFECTIVE quadratic weights of a sum of squared residuals
(cost = 1/2 sum_i w_i ||r_i||^2). PIP multiplies its coefficients INSIDE the norms (docs/physics.md#cost-weights),
so its effective weights are the squares of its parameters; ``QPWeights.pip_original()`` gives them:

==================  ===========================  ===========  ==============  =====================================
term                residual (units)             PIP (eff.)   ours (default)  why
==================  ===========================  ===========  ==============  =====================================
rotation            ddq_ang - dw_des (rad/s^2)   1            3               see below
rotation_ankles     the same, ankles 7 / 8       1            0.1             see below
position            J ddq + dJ v - a_des (m/s^2) 1            8 (arms 1)      see below
force               max(d, d_min) lambda (N*m)   100          100             unchanged
force_min_height    d_min (m)                    0.005        0.001           see below
root_residual       tau_root (N, N*m)            0.01         0.1             see below
joint_torque        tau (N*m)                    1e-4         1e-4            unchanged
==================  ===========================  ===========  ==============  =====================================

Why (the measured figures behind these choices: docs/physics.md#measurements). At rest the optimum splits the
weight m*g between the root residual r and the n sole points as r = m g / (1 + n w_res / (w_force d_min^2)). With
PIP's weights and our 8 sole points that is m g / 33, carried by the non-physical root force. The same
floor-contact force price (w_force d_min^2 = 2.5e-3 per N^2) also biases the posture: the body leans to unload the
heels. Lowering the Signorini clamp d_min to 1 mm makes a floor point's force 25x cheaper (points 5 mm above the
floor cost what PIP's floor points cost; 5 cm above, 2500x more than ours on the floor) and w_res = 0.1 makes the
residual 10x dearer: r = m g / 8001.

Position PD weights 8 (root, trunk, legs) and 1 (arms) (PIP: 1 everywhere). With held feet the distance walked
is set by the stride the reference ROTATIONS give the legs; the reference VELOCITIES only enter through the
position PD. At weight 1 the rotations win: driven by the shipped networks (whose leg rotations under-swing, like
every regressed pose) the physics walked short of the ground truth, worse than the kinematics' own integrated
root velocity. The arms do not carry the body: tracking their estimated velocities harder only pulls them off the
estimated rotations, so they keep PIP's 1. The price: a larger non-physical root residual force (which carries
what the contacts cannot explain) on walks. Quiet standing is unchanged (a still reference has no velocity to
track).

Rotation weight 3 (PIP: 1), with the deadbeat rotation gain kp_rot = 1/dt^2 (pd.py) and the foot lock from a
contact probability of 0.75 (``VelocityBounds.foot_probability_cap``; PIP 0.85). The physics output is a filtered
copy of the reference: the rotation weight against the position PD sets how closely it follows the networks'
rotations, i.e. the trade between pose error (SIP) and smoothness (jitter); the lock trades foot skating against
pose and translation. Driven by the networks on the 21 test takes (the table of weights against metrics:
docs/physics.md#measurements): rotation weight 1 / 1.5 / 2 / 2.5 / 3 raised SIP over the networks' by 0.81 /
0.44 / 0.31 / 0.23 / 0.18 deg at absolute jitter 0.37 / 0.40 / 0.43 / 0.45 / 0.47 km/s^3 (networks 1.94) with
PIP's lock; with the lock at 0.75 instead, rotation weight 3 gives +0.22 deg, +0.25 cm and foot skating
0.73 mm/frame (1.18 with PIP's lock): the smallest weight and the lock that keep the pose within 0.3 deg /
0.3 cm of the networks' and the skating under 1 mm/frame.

Rotation weight 0.1 on the ankles (SMPL 7, 8). The networks do not estimate the ankles: their output holds each foot
at identity relative to its shank, whatever the foot does. Tracking that at weight 3 pitches a landing foot with
its shank, so the foot comes down on its toe or heel, or is held in the air, instead of landing flat. At 0.1 the
contacts and the position PD of the ankle joint set the foot, and the reference still pulls it towards its shank.
Measured (stop 22, docs/physics.md#measurements), network-driven on the 21 test takes: SIP / positional error
9.23 / 3.98 -> 9.21 / 3.93, jitter 0.45 -> 0.43, foot skating 0.73 -> 0.65 mm/frame, drift 9.7 -> 9.5 %; prefix
bags drift 4.8 -> 4.2 %, runs 6.4 -> 4.5 %. Ground-truth-driven walks: joint error 0.39-0.78 -> 0.17-0.56 cm, root
residual 5.1-18.6 -> 4.5-15.4 % of m g.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .contact import ContactConfig
from .friction import FrictionConeConfig
from .humanoid import HumanoidConfig
from .pd import PDGains

__all__ = ["QPWeights", "VelocityBounds", "SolverConfig", "FallbackConfig", "PhysicsConfig"]


def _positive(obj, names, allow_zero=False):
    for n in names:
        v = getattr(obj, n)
        if not np.isfinite(v) or (v < 0.0 if allow_zero else v <= 0.0):
            raise ValueError(f"{type(obj).__name__}.{n} must be {'>= 0' if allow_zero else '> 0'}, got {v}")


@dataclass(frozen=True)
class QPWeights:
    rotation: float = 3.0             # PIP: 1 (see the table)
    rotation_ankles: float = 0.1      # PIP: 1 (the rotation weight); the ankles, which the networks do not estimate
    position: float = 8.0             # PIP: 1 (see the table); root, trunk and legs
    position_arms: float = 1.0        # PIP: 1; the arm joints (pd.ARM_JOINTS)
    force: float = 100.0              # 1/m^2: cost w * max(height, force_min_height)^2 * |lambda|^2
    force_min_height: float = 0.001   # m (PIP: 0.005)
    root_residual: float = 0.1        # on the residual force (N)
    root_residual_torque: float = 0.1  # on the residual torque (N m)
    joint_torque: float = 1e-4
    acceleration_regulariser: float = 1e-8  # on all of ddq: keeps P positive definite with the position PD off

    def __post_init__(self) -> None:
        _positive(self, ("rotation", "rotation_ankles", "force", "force_min_height", "root_residual",
                         "root_residual_torque", "joint_torque", "acceleration_regulariser"))
        _positive(self, ("position", "position_arms"), allow_zero=True)

    @classmethod
    def pip_original(cls) -> "QPWeights":
        """PIP's released weights as effective quadratic weights (coefficients squared)."""
        return cls(rotation=1.0, rotation_ankles=1.0, position=1.0, position_arms=1.0, force=100.0,
                   force_min_height=0.005, root_residual=0.01, root_residual_torque=0.01, joint_torque=1e-4)


@dataclass(frozen=True)
class VelocityBounds:
    """PIP's next-step velocity boxes, plus the foot anchor and rolling (optimizer.py; docs/physics.md#velocity-bounds).

    ``foot_anchor``: the point whose horizontal velocity a foot's rows bound -- "ball" (toe base, SMPL 10/11:
    PIP's contact joint; default), "sole_centre" or "edge" (the sole edge the foot stands on, blending in over
    ``foot_edge_height``). Driven by ground truth, "ball" holds the toe base and the root best but lets the rigid
    toe tips slide in toe-off; "edge" holds the sole corners but then the toe base slides (a rigid foot cannot hold
    both; figures: docs/physics.md#measurements). ``foot_roll_height`` /
    ``foot_roll_speed``: a held foot's heel (toe) corners may rise at up to foot_roll_speed when the reference
    foot's heel (toe) is higher than its toe (heel) by foot_roll_height (linear below; 0 disables rolling).
    ``foot_pivot_rate`` / ``foot_pivot_angle``: a held foot may yaw (pivot about its anchor, the ball of the foot)
    at up to foot_pivot_rate towards the reference foot's heading once that differs from the current one by
    foot_pivot_angle (linear below; 0 disables pivoting: the original yaw lock). PIP itself bounds only the foot
    joint's linear velocity, so its feet pivot freely. Pivoting lowers the root orientation error on the
    ground-truth turns and leaves the walks unchanged (docs/physics.md#measurements).
    ``bound_swing_feet``: PIP bounds both feet's velocities by th(c) whether they touch the floor or not, so a
    swing foot with c = 0.01 may not move faster than 4.3 m/s horizontally nor rise faster than that; a running
    swing foot moves at 6-7 m/s, and the networks' probabilities of a swing foot are 0.005-0.05, not 0. False
    (default): a SWING foot -- not in contact and its probability at most ``contact.foot_prob_on`` -- keeps only
    its floor rows (no sole corner below z = 0) and moves freely otherwise; a foot in contact, or one C_F calls
    supporting before it is down, is bounded as in PIP. Measured on the test takes: docs/physics.md#measurements.
    """

    foot_probability_cap: float = 0.75   # th(c) = -ln(min(c, cap-) / cap) m/s (PIP: 0.85)
    foot_probability_floor: float = 1e-4  # c below this is treated as this (th <= 9 m/s)
    foot_lock_speed: float = 1e-6        # m/s added to th(c): the bound at c >= cap (PIP's cap- gives 1.2e-5)
    nonfoot_sliding_speed: float = 0.1   # m/s, horizontal bound of non-foot contacting joints (PIP code)
    max_vertical_speed: float = 100.0    # m/s, upper vertical bound of non-foot contacts
    slack: float = 1e-6                  # m/s added to upper foot bounds (PIP's 1e-6)
    foot_anchor: str = "ball"            # point whose horizontal velocity the foot rows bound: "ball" | "sole_centre" | "edge"
    foot_edge_height: float = 0.005      # m: heel-toe height difference at which "edge" anchors fully on an edge
    foot_roll_height: float = 0.01       # m: reference heel-toe height difference for a full roll (0: no rolling)
    foot_pivot_rate: float = 5.0         # rad/s: yaw rate allowed to a held foot towards the reference heading
    foot_pivot_angle: float = 0.05       # rad: foot heading error (reference - current) for the full allowance
    foot_roll_speed: float = 5.0         # m/s: upward speed allowed to the edge leaving the floor at full roll
    bound_swing_feet: bool = False       # PIP: th(c) bounds every foot; False: not a swing foot (see below)

    def __post_init__(self) -> None:
        if not 0.0 < self.foot_probability_cap <= 1.0:
            raise ValueError("foot_probability_cap must be in (0, 1]")
        if not 0.0 < self.foot_probability_floor < self.foot_probability_cap:
            raise ValueError("foot_probability_floor must be in (0, foot_probability_cap)")
        _positive(self, ("nonfoot_sliding_speed", "max_vertical_speed"))
        _positive(self, ("slack", "foot_roll_height", "foot_roll_speed", "foot_pivot_rate"), allow_zero=True)
        _positive(self, ("foot_pivot_angle",))
        if self.foot_anchor not in ("ball", "sole_centre", "edge"):
            raise ValueError(f"foot_anchor must be 'ball', 'sole_centre' or 'edge', got {self.foot_anchor!r}")
        _positive(self, ("foot_edge_height",))
        _positive(self, ("foot_lock_speed",))


@dataclass(frozen=True)
class SolverConfig:
    """``name``: 'daqp' (default, chosen by measurement: bench_physics), 'osqp' or 'quadprog'."""

    name: str = "daqp"
    osqp_eps: float = 1e-6
    daqp_primal_tol: float = 1e-6
    fallback_solver: str | None = "quadprog"  # tried once on a failed primary solve (None: skip)

    def __post_init__(self) -> None:
        _positive(self, ("osqp_eps", "daqp_primal_tol"))

    def options(self, name: str | None = None) -> dict:
        name = self.name if name is None else name
        if name == "osqp":
            return {"eps_abs": self.osqp_eps, "eps_rel": self.osqp_eps}
        if name == "daqp":
            return {"primal_tol": self.daqp_primal_tol}
        return {}


@dataclass(frozen=True)
class FallbackConfig:
    """Acceptance tests of a QP solution and input validation limits."""

    max_solution_norm: float = 1e5          # |x|_inf above this is rejected (PIP: |x| > 1e4)
    max_equality_residual: float = 1e-2     # N (or N*m), equation of motion
    max_friction_violation: float = 1e-2    # N
    max_velocity_violation: float = 1e-3    # m/s, velocity boxes
    max_bound_violation: float = 1e-3       # N, inactive contact forces
    max_reference_speed: float = 50.0       # m/s: joint_velocity_world above this is invalid input
    rotation_tolerance: float = 1e-3        # |R^T R - I|_max above this is invalid input

    def __post_init__(self) -> None:
        _positive(self, ("max_solution_norm", "max_equality_residual", "max_friction_violation",
                         "max_velocity_violation", "max_bound_violation", "max_reference_speed",
                         "rotation_tolerance"))


@dataclass(frozen=True)
class PhysicsConfig:
    dt: float = 1.0 / 60.0                # s (60 Hz)
    humanoid: HumanoidConfig = field(default_factory=HumanoidConfig)
    gains: PDGains = field(default_factory=PDGains)
    weights: QPWeights = field(default_factory=QPWeights)
    contact: ContactConfig = field(default_factory=ContactConfig)
    friction: FrictionConeConfig = field(default_factory=FrictionConeConfig)
    velocity: VelocityBounds = field(default_factory=VelocityBounds)
    solver: SolverConfig = field(default_factory=SolverConfig)
    fallback: FallbackConfig = field(default_factory=FallbackConfig)
    compute_zmp: bool = True

    def __post_init__(self) -> None:
        if not np.isfinite(self.dt) or not 1e-4 <= self.dt <= 0.1:
            raise ValueError(f"dt must be in [1e-4, 0.1] s, got {self.dt}")
