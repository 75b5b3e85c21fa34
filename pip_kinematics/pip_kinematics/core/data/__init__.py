"""Motion datasets: readers that turn mocap files into :class:`MotionSequence` takes on our skeleton.

Public entry: :func:`load_motion` (``.bvh``, ``.bvh.gz``, ``.amc``, ``.amc.gz``). Errors: :class:`MotionFileError`.
Building blocks: :mod:`.bvh`, :mod:`.asf_amc` (readers/writers -> :class:`SourceMotion`), :mod:`.retarget`
(skeleton maps, direction-based retargeting: ``from pip_kinematics.core.data.retarget import retarget``),
:mod:`.resample` (60 Hz).
"""
from pip_kinematics.core.data.errors import MotionFileError
from pip_kinematics.core.data.motion import DT, FPS, MotionSequence
from pip_kinematics.core.data.registry import load_motion, load_source, register_reader
from pip_kinematics.core.data.retarget import SkeletonMap, find_skeleton_map, register_skeleton_map
from pip_kinematics.core.data.source import SourceMotion

__all__ = ["MotionFileError", "MotionSequence", "FPS", "DT", "load_motion", "load_source", "register_reader",
           "SkeletonMap", "register_skeleton_map", "find_skeleton_map", "SourceMotion"]
