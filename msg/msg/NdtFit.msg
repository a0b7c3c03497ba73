# Fit of the nonlinear diffusion transport (NDT) model to the flow estimates gathered so
# far (paper Eq. (1) and Eq. (16)):
#   v_mean    = (c  v_vib / mu^2)  |grad h| / (1 - (|grad h| / mu)^2)
#   v_surface = (c0 v_vib / mu0^2) |grad h| / (1 - (|grad h| / mu0)^2)
# by nonlinear least squares. Refitted as data accumulates. SI units (REP 103).

# stamp: the stamp of the latest FlowEstimate included.
std_msgs/Header header

float64 c               # [1] bulk conversion efficiency (paper: 0.068)
float64 c_err           # [1] its standard error
float64 mu              # [1] bulk friction coefficient in Eq. (1) (fixed or fitted)
float64 mu_err          # [1] its standard error (0 when fixed)
float64 c0              # [1] surface conversion efficiency, Eq. (16) (paper: 0.11)
float64 c0_err          # [1] its standard error
float64 mu0             # [1] mu in Eq. (16): the fixed value, or (mu fitted) the bulk fit's mu, held as the paper does
float64 mu0_err         # [1] its standard error (0: held)
bool mu_fixed           # true: mu held at the given value; false: mu fitted with c in Eq. (1)
uint32 n_points         # [1] (slope, v_mean) points in the bulk fit
uint32 n_points_surface # [1] (slope, v_surface) points in the surface fit
bool valid              # bulk fit converged with enough points
bool surface_valid      # surface fit converged with enough points
float64 v_vib           # [m/s] maximum vibration velocity A 2 pi f used
float64 t_start         # [s] paper time of the first estimate included
float64 t_end           # [s] paper time of the last estimate included
float64 slope_min       # [1] smallest |grad h| included
float64 slope_max       # [1] largest |grad h| included
