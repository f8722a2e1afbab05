# Parameters of the Open Source Leg adapter (rlks-osl): the knee's finite-state impedance controller
# on opensourceleg's Dephy actuator and load cell, the tuner's commands in, the knee's stream out
# (for rlks-gait-cycles with phase:=true; its rate_hz and weight_n the same as here).
#   rlks-osl --ros-args --params-file rlks_ros/params/osl.yaml -p weight_n:=686.7 \
#     -p "loadcell_matrix:=[...36 values...]" -r __ns:=/subject1
# (offline:=true runs the library's offline actuator and load cell: no hardware.)
/**:
  ros__parameters:
    joint: knee               # the joint's name in knee_state
    port: /dev/ttyACM0        # the knee actuator's serial port
    firmware_version: "7.2.0"
    gear_ratio: 41.5          # the OSL knee: 9 x 83/18
    rate_hz: 500              # the loop's rate and the actuator's streaming frequency, Hz
    weight_n: 0.0             # the subject's weight, N (required: the phase rules' unit of load)
    load_sign: -1.0           # knee_load's force.z = load_sign x Fz (the OSL's load cell: Fz < 0 loaded)
    loadcell_bus: 1           # I2C bus and address of the Dephy load cell amplifier
    loadcell_address: 102     # 0x66
    calibrate: true           # home the knee and zero the load cell at the first activation (Enter)
    safety_band: 0.5          # commands within prescribed +- 50 % ...
    max_step: 0.1             # ... and 10 % of |prescribed| from the last one
    offline: false
    autostart: true
