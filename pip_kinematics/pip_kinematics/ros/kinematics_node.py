"""kinematics node: ``pip_msgs/ImuFrame`` -> ``pip_msgs/BodyKinematics`` + ``pip_msgs/BodyPose`` (the PIP RNN stack).

Topics (relative names, default namespace ``/pip``):

- subscribes ``imu_frame`` (``pip_msgs/ImuFrame``, reliable keep-last 60)
- publishes ``body_kinematics`` (``pip_msgs/BodyKinematics``: 24 local rotations, world joint velocities,
  root-relative joint positions, left/right foot contact probabilities), ``kinematics_pose`` (``pip_msgs/BodyPose``:
  the networks' pose with the root translation integrated from the estimated root velocity, the paper's "without
  physics" output), both with the header (stamp and frame_id) of the ImuFrame they came from,
  ``kinematics/ready`` (``std_msgs/Bool``, transient local) and ``/diagnostics``

Per frame it runs :class:`pip_kinematics.runtime.kinematics_stage.KinematicsStage` (the stage ``pip-process``
runs too): one frame in, one frame out, LSTM state carried. Behaviour, in order of the stream:

- **Start-up**: the weights are loaded (``weights``; empty = the shipped weights, :func:`resolve_weights_path`),
  the kernel runs ``warmup_frames`` dummy frames (TorchScript specialises on the first calls) and the estimator is
  reset; only then ``kinematics/ready`` turns true. A missing or malformed weights file logs one clear error and
  the process exits with status 2 (no crash loop: a supervisor sees a configuration error, not a crash).
- **Learned initialisation** (live protocol, docs/kinematics.md#live-and-offline-protocol): the first frame seeds
  I_PL with the leaf joint positions of the calibration T-pose and I_VA with zero velocity. The integrated root
  translation starts at ``initial_root_translation`` (NaN components: x = y = 0, z = the T-pose pelvis height of
  ``height_m``).
- **Gaps**: a stamp gap longer than ``reseed_after_gap_s`` re-seeds the networks from the LAST ESTIMATED pose (not
  from a T-pose) and the translation is not integrated across the gap (one frame's step is used). A stamp going
  backwards (a replay restarted) is treated the same way (``reseed:gap``, ``reseed:stamp_backwards`` in the
  diagnostics); a frame with the previous frame's stamp is a duplicate and dropped (``drop:duplicate``).
- **Uncalibrated frames** (``ImuFrame.calibrated`` false: raw sensor orientations): by default they are dropped
  and counted (``drop:uncalibrated``) and the diagnostics say "waiting for calibration": no pose computed from raw
  orientations reaches a robot, and the physics node starts at the first calibrated frame. With
  ``process_uncalibrated`` true they are processed anyway (every input frame then has an output), with a
  throttled warning; their estimates are meaningless, and on the FIRST calibrated frame after them the estimator
  and the translation are reset as at start-up (the subject has just held the calibration T-pose, which is
  exactly the seed).
- **Invalid frames** (wrong sensor set, non-finite values, missing free accelerations) are dropped, counted
  (``drop:invalid``) and warned about (throttled); the sensor order of a valid frame may differ from
  ``IMU_SITES``: it is reordered by name. Bytes that are no ImuFrame at all (the subscription is raw, decoded by
  :mod:`pip_kinematics.runtime.cdr`) are dropped as ``drop:malformed``.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node

from pip_kinematics.core.native import _kernels
from pip_kinematics.runtime.graph import GRAPH
from pip_kinematics.runtime.kinematics_stage import PARAMETERS, stage_from_params
from pip_kinematics.ros.node_common import (
    DEFAULT_NAMESPACE,
    NodeHealth,
    NodeReporter,
    NodeUsage,
    StageCallback,
    create_endpoints,
    declare_parameters,
    spin_node,
    wait_for_peers,
)

SPEC = GRAPH.node("kinematics")


class KinematicsNode(Node):
    """The kinematics node (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)
        super().__init__(SPEC.name, **kwargs)
        self.params = p = declare_parameters(self, PARAMETERS)
        log = self.get_logger()
        self.health = NodeHealth(self, inputs=["in:imu_frame"], period_s=p["diagnostics_period"])
        self.health.set_status(DiagnosticStatus.WARN, "loading weights")
        self.report = NodeReporter(self, self.health)
        # endpoints first: DDS discovery matches them in the background while torch imports and the weights load
        # (no callback runs before spin; frames sent meanwhile wait in the reader queue), so that output resumes
        # as soon as ready turns true, also after a restart mid-stream
        self._on_frame = StageCallback(self, "in:imu_frame")
        self.pubs, self.subs = create_endpoints(self, SPEC, {"imu_frame": self._on_frame})
        t0 = time.perf_counter()
        try:
            from pip_kinematics.core.nets.estimator import resolve_weights_path

            t_import = time.perf_counter()
            self.stage = stage_from_params(p)
        except ValueError as exc:
            log.error(str(exc))
            raise
        est = self.stage.estimator
        if p["device"] != "cpu" and est.device.type == "cpu":
            log.warning(f"device {p['device']!r} is not available: running on cpu")
        self.weights_path = str(resolve_weights_path(p["weights"] or None))
        self.health.set_value("weights", self.weights_path)
        self.health.set_value("device", str(est.device))
        self.health.set_value("backend", est.backend)
        backend = f"{est.backend} ({_kernels.int8_path()} product)" if est.backend == "int8" else est.backend
        log.info(f"weights {self.weights_path} loaded and warmed up in {time.perf_counter() - t0:.2f} s (torch "
                 f"import {t_import - t0:.2f} s; device {est.device}, backend {backend}, {p['threads']} thread(s))")
        unmatched = wait_for_peers(self, SPEC, self.pubs, self.subs)
        if unmatched:
            self.get_logger().info(f"ready; no peer matched yet ({', '.join(unmatched)})")
        self.health.set_status(DiagnosticStatus.OK, "running")
        self.health.set_ready(True)


USAGE = NodeUsage(SPEC.name, SPEC.package, __doc__.split("\n\n")[0].replace("``", ""), PARAMETERS,
                  config="kinematics.yaml")


def main(args: list[str] | None = None) -> int:
    """``kinematics [--help] [--ros-args ...]``; ``args``: the command line, program first (default sys.argv)."""
    return spin_node(KinematicsNode, args, USAGE)


if __name__ == "__main__":
    raise SystemExit(main())
