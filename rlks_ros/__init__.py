"""RL-KS: reinforcement learning with knowledge shaping, and a ROS 2 tuning system."""

__version__ = "0.1.0"
