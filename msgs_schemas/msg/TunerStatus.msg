# Learning state of the impedance tuner, published once per handled gait cycle for a person
# (or a dashboard) to watch. Phase-indexed arrays have 4 entries in the fixed order
# STF, STE, SWF, SWE (one learning agent per phase).

# Bits of `events`: what happened at this cycle besides the learning update (0 = nothing).
uint16 EVENT_NONE=0
# A reset (service ~/reset) took effect: a new tuner, back to the initial impedance.
uint16 EVENT_RESET=1
# The operator rejected the command awaiting approval: the impedance is held.
uint16 EVENT_REJECTED=2
# Learning is paused: the command repeats the last one.
uint16 EVENT_PAUSED=4
# applied_impedance showed the device ran this cycle with another impedance than the last
# command (lost command, restarted plant): the tuner continued from the device's impedance.
uint16 EVENT_DEVICE_OVERRIDE=8
# The operator approved the command awaiting approval (step mode).
uint16 EVENT_APPROVED=16
# The update wanted knowledge and got none (server absent, slow or failing): alpha treated as 0.
uint16 EVENT_KNOWLEDGE_MISSING=32
# The cycle failed (fall or failure bound): the trial restarts.
uint16 EVENT_FAILURE=64
# The cycle's measurement was invalid (GaitFeatures.invalid): nothing learnt, the impedance held.
uint16 EVENT_INVALID=128
# The tuner switched to another source of its knowledge library (`source` names the new one).
uint16 EVENT_SOURCE_SWITCH=256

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

# A person whose strides vary (the tuner's person loop): the mean gait estimated at the impedance
# this cycle was walked at, from the estimate_cycles cycles walked there, this one included
# (0: no estimate, the paper's loop or a failed cycle; the two arrays are then 0).
# mean_error: per phase [peak angle error rad, duration error s], phase-major (index 2 * phase + j).
uint32 estimate_cycles
float64[8] mean_error
# The standard errors of mean_error, same layout (rad, s).
float64[8] mean_error_se

# What happened at this cycle: a sum of EVENT_* bits (0 = EVENT_NONE).
uint16 events

# The knowledge source the tuner plans with: a library source's name, else the coupled source
# model's version; empty when the mode uses no coupled source model.
string source
# Free-text note for a person (e.g. why the tuner is paused); may be empty.
string message
