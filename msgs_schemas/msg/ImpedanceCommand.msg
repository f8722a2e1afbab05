# Impedance parameters of the finite-state knee controller, published by the tuner in answer
# to one GaitFeatures message. In phase p the knee torque is
#   T = stiffness[p] * (theta - equilibrium_angle[p]) + damping[p] * omega.
# Every array has 4 entries in the fixed phase order STF, STE, SWF, SWE.

# header.stamp: time the command was computed (tuner clock); header.frame_id: unused.
std_msgs/Header header

# The GaitFeatures.cycle this command answers; the plant applies it from the next gait
# cycle on (dimensionless).
uint32 cycle

# Stiffness K per phase (N m/rad).
float64[4] stiffness

# Damping B per phase (N m s/rad).
float64[4] damping

# Equilibrium knee angle theta_e per phase (rad); same sign convention as
# GaitFeatures.peak_angle.
float64[4] equilibrium_angle
