# Learning state of the impedance tuner, published once per handled gait cycle for a person
# (or a dashboard) to watch. Phase-indexed arrays have 4 entries in the fixed order
# STF, STE, SWF, SWE (one learning agent per phase).

# header.stamp: time the status was produced (tuner clock).
std_msgs/Header header

# The GaitFeatures.cycle this status refers to (dimensionless).
uint32 cycle

# Learning iteration i, the index of alpha_i (dimensionless).
uint32 iteration

# Trial counter; a failure restarts a trial from the initial impedances (dimensionless).
uint32 trial

# Knowledge weighting factor alpha_i in [0, 1] applied to Q' in this iteration
# (dimensionless; 0 when no knowledge is used).
float64 alpha

# Stage cost of this cycle, per phase (dimensionless).
float64[4] cost

# Task similarity D (Definition 2 of the RL-KS paper) at the current (x, u), per phase
# (same units as the cost-to-go, dimensionless); NaN when it cannot be computed.
float64[4] similarity

# Similarity threshold tau against which similarity is compared (dimensionless).
float64 similarity_threshold

# Jump-start benefit C of the transfer (eq. 69), one value for the run (dimensionless);
# NaN until enough cycles have been seen to compute it.
float64 benefit

# Phase in tolerance this cycle: |peak_angle_error| and |duration_error| within bounds.
bool[4] in_tolerance

# Parameter clipped by the safety limits this cycle, phase-major:
# index 3 * phase + j with j = 0 stiffness, 1 damping, 2 equilibrium_angle.
bool[12] clipped

# The run has met its success criterion (e.g. 7 of the last 10 cycles in tolerance).
bool success

# The knowledge server answered and Q' is in use.
bool knowledge_available

# Learning is paused (commands are held at their last value).
bool paused

# The next command waits for a person's approval before it is sent.
bool awaiting_approval

# Free-text note for a person (e.g. why the tuner is paused); may be empty.
string message
