# Kinematic body estimate of one frame (output of the kinematics networks, input of physics).
#
# Parallel arrays over the 24 SMPL joints in SMPL index order (joint_names gives the order, e.g. "pelvis",
# "left_hip", ...; the single source of these names is pip_kinematics.core.skeleton.JOINT_NAMES).
# World frame: REP 103 (x forward, y left, z up), metres, seconds.

# stamp: copied from the pip_msgs/ImuFrame this estimate was computed from. frame_id: the world frame (e.g. "odom").
std_msgs/Header header

# The 24 joint names, in the order of the per-joint arrays below.
string[] joint_names

# Local joint rotations, ROS order (x, y, z, w): the rotation of each joint's frame relative to its parent joint's
# frame (child -> parent). Entry 0 (the root, pelvis) is the pelvis orientation relative to the world frame.
# In the T-pose every entry is the identity.
geometry_msgs/Quaternion[] local_rotation

# Linear velocity of each joint in the world frame, m/s (global velocity, including the root's motion).
geometry_msgs/Vector3[] joint_velocity

# Position of each joint relative to the pelvis (root) joint, m: p_joint - p_pelvis, expressed in the WORLD frame's
# axes (not rotated into the pelvis frame). Entry 0 is therefore (0, 0, 0).
geometry_msgs/Point[] joint_position

# Probability in [0, 1] that each foot is in contact with the ground, in the order (left foot, right foot).
float32[] contact_probability
