# Ground contact of one frame as solved by the physics optimizer (pip_physics).
# World frame: REP 103 (x forward, y left, z up), floor z = 0, metres, newtons.

# Solver status values.
uint8 SOLVER_OK=0        # the QP was solved to tolerance
uint8 SOLVER_FALLBACK=1  # the primary solve failed; a fallback (e.g. previous state or relaxed problem) was used
uint8 SOLVER_FAILED=2    # no usable solution on this frame; forces are zero and the state was held

# stamp: copied from the IMU frame this result was computed from. frame_id: the world frame (e.g. "odom").
std_msgs/Header header

# Every contact point of the body model, in a fixed order, whether in contact or not.
ContactPoint[] contacts

# Sum of all contact forces acting on the body, world frame, N.
geometry_msgs/Vector3 total_force

# Centre of pressure of the contact forces on the floor plane z = 0, world frame, m.
# All components are NaN when the total vertical force is zero (no contact).
geometry_msgs/Point center_of_pressure

# Zero moment point computed from the motion (rate of change of centroidal momentum and gravity), on the floor
# plane z = 0, world frame, m. NaN when undefined (no vertical load, e.g. in flight).
geometry_msgs/Point zero_moment_point

# One of the SOLVER_* constants above.
uint8 solver_status

# Wall-clock time spent in the optimizer for this frame, s.
float32 solve_time

# Number of frames since the node started whose solver_status was not SOLVER_OK (cumulative).
uint32 fallback_count
