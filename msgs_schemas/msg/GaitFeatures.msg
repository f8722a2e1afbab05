# Features of one gait cycle of the simulated (or real) knee prosthesis, published once per
# cycle by the gait-sim node, or by the gait-cycle node from the knee's joint-state stream. Every phase-indexed array has 4 entries in the fixed order
# STF, STE, SWF, SWE (stance flexion, stance extension, swing flexion, swing extension);
# the constants below give the indices.

uint8 STF=0
uint8 STE=1
uint8 SWF=2
uint8 SWE=3
uint8 NUM_PHASES=4

# header.stamp: time at the end of the cycle (plant clock); header.frame_id: unused.
std_msgs/Header header

# Gait-cycle counter, starting at 0 and increasing by 1 per cycle (dimensionless).
uint32 cycle

# Knee angle at the extremum of each phase (rad); sign convention of the plant.
float64[4] peak_angle

# Duration of each phase (s).
float64[4] duration

# Measured minus target peak angle, per phase (rad).
float64[4] peak_angle_error

# Measured minus target phase duration, per phase (s).
float64[4] duration_error

# True when the device detected a failed cycle (the walker fell or buckled, a phase was missing,
# the cycle timed out); the feature arrays then describe the cycle up to the failure. The tuner
# applies the failure bounds on the errors itself.
bool fell

# Why the cycle failed, empty when fell is false (free text, e.g. "fall", "peak_angle_error STF").
string failure_reason

# True when the cycle's samples could not be trusted (the gait-cycle node: samples missing beyond
# its limit, a gap, stamps out of order, non-finite values): the feature arrays are then 0 and
# invalid_reason says why. The tuner holds the impedance and learns nothing from such a cycle. A
# device that measures its own features leaves it false.
bool invalid
string invalid_reason

# Normalised body weight of the subject the plant simulates (dimensionless, the paper's model
# units: 0.08 to 0.12, source subject 0.10); NaN when unknown.
float64 body_weight
