# Parameters of the gait-cycle node (rlks-gait-cycles): a knee's joint-state stream in, one
# GaitFeatures per gait cycle out.
#   rlks-gait-cycles --ros-args --params-file rlks_ros/params/gait_cycles.yaml \
#     -p weight_n:=686.7 -r __ns:=/subject1
/**:
  ros__parameters:
    joint: knee               # the knee joint's name in knee_state's JointState
    weight_n: 0.0             # the subject's weight, N (required: the unit of knee_load's force.z)
    rate_hz: 500.0            # the stream's nominal sample rate, Hz
    max_missing: 0.05         # a cycle with more of its samples missing is invalid
    max_gap_periods: 2.5      # a longer interval between samples makes the cycle invalid
    cycle_min_s: 0.4          # shorter cycles are failed cycles
    cycle_max_s: 1.8          # no heel strike by then: a timeout (a failed cycle)
    autostart: true
