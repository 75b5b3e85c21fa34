# One contact point of the body with the ground (unstamped: the frame and time are the parent message's, i.e. the
# world frame and stamp of pip_msgs/ContactForces).

# Name of the contact point, e.g. "left_heel", "left_toe", "right_heel", "right_toe".
string name

# Position of the contact point in the world frame, m.
geometry_msgs/Point position

# Ground reaction force acting ON the body at this point, world frame, N.
geometry_msgs/Vector3 force

# true when the physics optimizer treated this point as in contact on this frame.
bool in_contact
