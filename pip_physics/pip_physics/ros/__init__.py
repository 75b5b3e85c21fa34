"""ROS 2 node shell of pip_physics around :mod:`pip_physics.runtime`."""
