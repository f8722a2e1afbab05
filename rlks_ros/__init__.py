"""RL-KS: reinforcement learning with knowledge shaping, and a ROS 2 tuning system."""

# Before anything loads numpy or torch: the same numerical kernels on every x86-64 CPU with AVX2
# (`rlks_ros.numerics`), so a run reproduces its record on any such machine.
from rlks_ros import numerics as _numerics

_numerics.pin()

__version__ = "0.1.0"
