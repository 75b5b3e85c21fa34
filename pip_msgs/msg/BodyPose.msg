# Full-body pose of one frame with global translation (kinematics_pose: the networks' pose with the root
# translation integrated from the estimated root velocity; body_pose: the physics output; ground_truth in
# converted bags).
#
# Parallel arrays over the 24 SMPL joints in SMPL index order. World frame: REP 103 (x forward, y left, z up), m.

# stamp: copied from the IMU frame this pose was computed from. frame_id: the world frame (e.g. "odom").
std_msgs/Header header

# The 24 joint names, in the order of the per-joint arrays below.
string[] joint_names

# Local joint rotations, ROS order (x, y, z, w): each joint frame relative to its parent's frame; entry 0 (pelvis)
# is relative to the world frame.
geometry_msgs/Quaternion[] local_rotation

# Position of the root (pelvis) joint in the world frame, m. The floor is z = 0.
geometry_msgs/Point root_translation

# Global position of each joint in the world frame, m (entry 0 equals root_translation).
geometry_msgs/Point[] joint_position
