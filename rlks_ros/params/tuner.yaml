# Parameters of the tuner node (rlks-tuner). `/**` matches the node in any namespace, so
#   rlks-tuner --ros-args --params-file rlks_ros/params/tuner.yaml -r __ns:=/subject1
# works for every subject. Floats need a decimal point (rclpy does not turn 1 into 1.0).
/**:
  ros__parameters:
    alpha0: 0.8               # knowledge weight alpha_0 (power schedule over gait cycles); 0.0 = naive
    seed: 0                   # seed of the four dHDP agents
    schedule: power           # power | exponential | harmonic | linear | constant | zero
    knowledge_timeout: 0.2    # s; a slower (or absent) knowledge server: update without knowledge
    safety_band: 0.5          # bounds: prescribed +- 50 % of |prescribed| (K, B >= 0)
    max_step: 0.1             # at most 10 % of |prescribed| change per parameter and cycle
    step_mode: false          # true: each command waits for the approve / reject service
    success_window: 10        # success: 7 of the last 10 cycles with every phase in tolerance
    success_count: 7
    # prescribed_impedance: [] # 12 values K, B, theta_e per phase STF, STE, SWF, SWE; default: shipped
