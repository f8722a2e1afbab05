# The knee controller's phase at one sample of the device's stream, for a device that publishes
# it (e.g. the state of an Open Source Leg finite-state controller). The gait-cycle node pairs it
# with the knee_state sample of the same stamp and then uses it instead of detecting the phase.

uint8 STF=0
uint8 STE=1
uint8 SWF=2
uint8 SWE=3

# header.stamp: the stamp of the knee_state sample it belongs to.
std_msgs/Header header

# The phase, one of STF, STE, SWF, SWE (0-3).
uint8 phase
