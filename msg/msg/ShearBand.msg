# Shear band structure of a DEM pile (paper Sec. IV B): the fit of Eq. (18)
# v_t = v_t0 exp(-z'/h_s) to the upper half (z' < h/2) of each time-averaged velocity
# profile with h > 5 d, and the fit of Eq. (19) h_s / h = a |grad h| over all profiles
# so far. Arrays are indexed by analysis position. SI units.

# stamp: that of the VelocityProfile fitted.
std_msgs/Header header

float32[] r             # [m] analysis positions
float32[] slope         # [1] |grad h| at each position
float32[] height        # [m] h at each position
float32[] v_t0          # [m/s] surface velocity from Eq. (18); NaN where not fitted
float32[] h_s           # [m] characteristic thickness of the fluidised layer; NaN where not fitted
float32[] h_s_over_h    # [1] h_s / h
bool[] valid            # profile thick enough (h > 5 d) and the fit converged
float64 a               # [1] slope of Eq. (19) over all valid profiles so far (paper: 2.41)
float64 a_err           # [1] its standard error
uint32 n_points         # [1] profiles in the Eq. (19) fit
