# Parameters of the recorder (python -m rlks_ros.nodes.recorder) for the four topics of a subject:
#   python -m rlks_ros.nodes.recorder --ros-args --params-file rlks_ros/params/recorder.yaml \
#     -p output_path:=bags/subject1.mcap -r __ns:=/subject1
/**:
  ros__parameters:
    output_path: ""           # empty: rlks_<UTC time>.mcap in the working directory
    topics:
      - "gait_features:rlks_msgs/msg/GaitFeatures"
      - "impedance_command:rlks_msgs/msg/ImpedanceCommand"
      - "applied_impedance:rlks_msgs/msg/ImpedanceCommand"
      - "tuner_status:rlks_msgs/msg/TunerStatus"
    # the plant's topics are latched: subscribe transient_local to get their last message too
    transient_local_topics: ["gait_features", "applied_impedance"]
    flush_period: 0.5
    compression: zstd
