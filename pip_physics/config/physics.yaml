# Parameters of the physics node (pip_physics). Values shown are the defaults. Use:
#   ros2 run pip_physics physics --ros-args --params-file this.yaml   (or -p name:=value)
# All are read-only (the model is built once at start). The <group>.<field> parameters are the
# fields of pip_physics.core.config.PhysicsConfig, validated by the config dataclasses (an invalid
# value: one error line, exit status 2).
# Generated from the parameter specs by `make params`; do not edit by hand.
/**/physics:
  ros__parameters:
    # --- node
    # world frame: header.frame_id of odom, contact_forces and body_pose (read-only)
    odom_frame: odom
    # child_frame_id of odom (the root body) (read-only)
    base_frame: pelvis
    # frame_id of grf/left (read-only)
    left_sole_frame: l_sole
    # frame_id of grf/right (read-only)
    right_sole_frame: r_sole
    # prefix of every frame_id published, TF included (e.g. 'alice/' for one of several bodies in one TF tree; the
    # URDF keeps the plain link names) (read-only)
    frame_prefix: ""
    # publish the body on /tf (odom -> pelvis and every URDF joint) and the sole frames on /tf_static (read-only)
    publish_tf: true
    # a stamp gap longer than this restarts the simulation from the received pose, s (0.001..3600; read-only)
    reset_after_gap_s: 0.5
    # quiet-standing frames simulated before ready (0..10000; read-only)
    warmup_frames: 10
    # period of /diagnostics messages, s (0.05..60; read-only)
    diagnostics_period: 1.0
    # time step of the simulation, s (the networks run at 60 Hz) (read-only)
    dt: 0.016666666666666666
    # --- humanoid
    # subject height, m (builds the skeleton) (read-only)
    humanoid.height_m: 1.75
    # subject mass, kg (scales de Leva's segment masses) (read-only)
    humanoid.mass_kg: 70.0
    # body mass distribution: de_leva (1996 segments) or pip (the original's point masses) (one of de_leva, pip;
    # read-only)
    humanoid.mass_model: de_leva
    # de Leva table: male or female (one of male, female; read-only)
    humanoid.sex: male
    # isotropic inertia of massless bodies, kg*m^2 (read-only)
    humanoid.regularising_inertia: 0.0001
    # de Leva CSV file; empty: the shared data's table (read-only)
    humanoid.anthropometry_csv: ""
    # body coordinates: spherical (singularity-free) or pip_euler (the original's Euler angles, to compare with it)
    # (one of spherical, pip_euler; read-only)
    humanoid.joint_model: spherical
    # --- gains
    # rotation PD stiffness, 1/s^2 (read-only)
    gains.kp_rot: 3600.0
    # rotation PD damping, 1/s (read-only)
    gains.kd_rot: 60.0
    # position PD stiffness, 1/s^2 (read-only)
    gains.kp_lin: 3600.0
    # position PD damping, 1/s (read-only)
    gains.kd_lin: 60.0
    # dual PD (rotation + position); false: rotation PD only (the paper's single-PD ablation) (read-only)
    gains.dual: true
    # --- weights
    # QP weight of the rotation tracking term (read-only)
    weights.rotation: 3.0
    # QP weight of the rotation tracking term of the ankles (the networks do not estimate them) (read-only)
    weights.rotation_ankles: 0.1
    # QP weight of the joint-position tracking term (root, trunk, legs) (read-only)
    weights.position: 8.0
    # QP weight of the joint-position tracking term of the arm joints (read-only)
    weights.position_arms: 1.0
    # QP weight of the height-weighted contact force penalty, 1/m^2 (read-only)
    weights.force: 100.0
    # smallest height used in the force penalty, m (read-only)
    weights.force_min_height: 0.001
    # QP weight of the non-physical root residual force (read-only)
    weights.root_residual: 0.1
    # QP weight of the non-physical root residual torque (read-only)
    weights.root_residual_torque: 0.1
    # QP weight of the joint torques (read-only)
    weights.joint_torque: 0.0001
    # small weight on all joint accelerations (keeps the QP convex) (read-only)
    weights.acceleration_regulariser: 1.0e-08
    # --- contact
    # contact probability above which a low foot enters contact (read-only)
    contact.foot_prob_on: 0.5
    # contact probability below which a foot leaves contact (read-only)
    contact.foot_prob_off: 0.15
    # lowest sole point height below which a foot may enter contact, m (read-only)
    contact.foot_height_on: 0.05
    # lowest sole point height above which a foot leaves contact, m (read-only)
    contact.foot_height_off: 0.06
    # a sole point at or below this height is always in contact, m (read-only)
    contact.penetration_height: 0.002
    # non-foot joint height at or below which it touches the floor, m (read-only)
    contact.joint_height_on: 0.0
    # non-foot joint height above which it leaves the floor, m (read-only)
    contact.joint_height_off: 0.01
    # frames after a (re)start in which a foot in contact leaves only by height (read-only)
    contact.start_hold_frames: 12
    # a foot whose probability fell keeps supporting the body until the other foot, whose probability is above
    # foot_prob_on, is down (read-only)
    contact.hand_over: true
    # --- friction
    # Coulomb friction coefficient (read-only)
    friction.mu: 0.6
    # facets of the linearised friction cone (>= 3) (read-only)
    friction.num_facets: 4
    # inscribed (true) or circumscribed (false) friction pyramid (read-only)
    friction.inner: true
    # contact normal (x, y, z) of the floor (read-only)
    friction.normal: [0.0, 0.0, 1.0]
    # rotation of the friction pyramid about the normal, rad (read-only)
    friction.facet_offset: 0.0
    # --- velocity
    # contact probability at which a foot's velocity bound is smallest (read-only)
    velocity.foot_probability_cap: 0.75
    # smallest contact probability used in the foot velocity bound (read-only)
    velocity.foot_probability_floor: 0.0001
    # foot velocity bound at full contact probability, m/s (read-only)
    velocity.foot_lock_speed: 1.0e-06
    # horizontal speed bound of non-foot contacts, m/s (read-only)
    velocity.nonfoot_sliding_speed: 0.1
    # upper vertical speed bound of non-foot contacts, m/s (read-only)
    velocity.max_vertical_speed: 100.0
    # slack added to the upper foot velocity bounds, m/s (read-only)
    velocity.slack: 1.0e-06
    # point whose horizontal velocity a foot's bound applies to: ball (toe base), sole_centre or edge (one of ball,
    # sole_centre, edge; read-only)
    velocity.foot_anchor: ball
    # heel-toe height difference at which the edge anchor sits fully on an edge, m (read-only)
    velocity.foot_edge_height: 0.005
    # reference heel-toe height difference for a full roll of a held foot, m (0: off) (read-only)
    velocity.foot_roll_height: 0.01
    # yaw rate a held foot may pivot at towards the reference heading, rad/s (0: off) (read-only)
    velocity.foot_pivot_rate: 5.0
    # foot heading error for the full pivot allowance, rad (read-only)
    velocity.foot_pivot_angle: 0.05
    # upward speed allowed to the sole edge leaving the floor at full roll, m/s (read-only)
    velocity.foot_roll_speed: 5.0
    # bound the velocity of a foot in the air by its contact probability too (the original); false: a swing foot is
    # only kept above the floor (read-only)
    velocity.bound_swing_feet: false
    # --- solver
    # QP solver: daqp, osqp or quadprog (one of daqp, osqp, quadprog; read-only)
    solver.name: daqp
    # OSQP absolute and relative tolerance (read-only)
    solver.osqp_eps: 1.0e-06
    # DAQP primal feasibility tolerance (read-only)
    solver.daqp_primal_tol: 1.0e-06
    # solver tried once when the primary fails; empty: none (one of "", daqp, osqp, quadprog; read-only)
    solver.fallback_solver: quadprog
    # --- fallback
    # a QP solution with |x|_inf above this is rejected (read-only)
    fallback.max_solution_norm: 100000.0
    # largest accepted equation-of-motion residual, N or N*m (read-only)
    fallback.max_equality_residual: 0.01
    # largest accepted friction cone violation, N (read-only)
    fallback.max_friction_violation: 0.01
    # largest accepted velocity bound violation, m/s (read-only)
    fallback.max_velocity_violation: 0.001
    # largest accepted force on an inactive contact, N (read-only)
    fallback.max_bound_violation: 0.001
    # reference joint speeds above this are invalid input, m/s (read-only)
    fallback.max_reference_speed: 50.0
    # |R^T R - I| above this makes an input rotation invalid (read-only)
    fallback.rotation_tolerance: 0.001
    # --- node
    # compute the ZMP from the centroidal momentum rate every frame (read-only)
    compute_zmp: true
