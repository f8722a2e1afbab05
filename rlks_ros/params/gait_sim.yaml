# Parameters of the gait sim node (rlks-gait-sim):
#   rlks-gait-sim --ros-args --params-file rlks_ros/params/gait_sim.yaml -r __ns:=/subject1
/**:
  ros__parameters:
    body_weight: 0.08         # normalised body weight of the simulated subject (0.05 .. 0.15)
    seed: 0                   # seed of the initial-impedance noise
    real_time_factor: 0.0     # 0.0 = as fast as possible; 1.0 = one cycle per simulated second
    init_noise: 0.1           # initial impedance = prescribed x (1 + U(-0.1, 0.1))
    autostart: true           # run the first cycle at start-up
    # initial_impedance: []   # 12 values K, B, theta_e per phase; default: prescribed with noise
