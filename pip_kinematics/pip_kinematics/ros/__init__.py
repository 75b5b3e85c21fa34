"""ROS 2 node shells of pip_kinematics: parameters, message <-> core conversion, one Node class per executable."""

import os as _os

# One BLAS thread per process, set before numpy loads, for the nodes and the tools (pip_physics.ros and
# pip_bringup_scripts import this package first). They run several processes on a few cores; OpenBLAS's
# default of one spinning thread per core made each process's small matrix products wait for the others'
# threads: measured on 2 cores, the physics step took 7.5-8.3 ms per frame in the node against 0.94 ms with one
# thread (end-to-end latency 33 ms -> 8 ms). Users can still override these variables.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
