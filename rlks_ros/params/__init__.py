"""Example parameter files of the nodes (``--ros-args --params-file rlks_ros/params/<node>.yaml``)."""
