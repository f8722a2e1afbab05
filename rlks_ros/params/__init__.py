"""Example parameter files of the nodes (``--ros-args --params-file rlks_ros/params/<node>.yaml``);
`rlks launch` gives each node its own."""

from pathlib import Path

PARAMS_DIR = Path(__file__).resolve().parent
"""Where the files are."""
