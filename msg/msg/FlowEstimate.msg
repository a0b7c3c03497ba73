# Flow estimates at a few analysis positions along the profiler line (paper Sec. III and
# the Appendix). Arrays are indexed by analysis position. SI units (REP 103).
#
# The flux and the surface velocity at time t need later profiles (t + lag), so a
# FlowEstimate is published once those have arrived: its stamp is that of the profile
# analysed, not the time of publication.

uint8 GEOMETRY_PLANAR = 0        # 2D pile: q(x) = 1/dt * int_0^x |dh| dx'
uint8 GEOMETRY_AXISYMMETRIC = 1  # 3D pile, laboratory: q(r) = 1/(r dt) * int_0^r |dh| r' dr'

# stamp: the stamp of the ProfileScan analysed (simulated time in heapflow).
std_msgs/Header header

float32[] r             # [m] analysis positions, distance from the disk centre
float32[] slope         # [1] local slope dh/dr by linear least squares over r +- half_window (negative: downhill outward); |grad h| = |slope|
float32[] height        # [m] surface height h at r, from the same least-squares line
float32[] flux          # [m^2/s] volume flux q(r, t) across r per unit length, Eq. (15); NaN where not valid
float32[] v_mean        # [m/s] depth-averaged velocity q / h; NaN where not valid
float32[] v_surface     # [m/s] surface velocity v_t0 by pattern matching, Eq. (A4); NaN where no lag passed
float32[] fcc           # [1] highest normalised cross-correlation peak f_cc among the lags (Eq. A2);
                        # the peak is the vertex of a parabola through three correlation samples,
                        # so it can exceed 1 by a little (1.000001 seen) when the match is near perfect
uint8[] lags_used       # [1] lags whose peak f_cc exceeded the threshold and entered Eq. (A4)
uint32[] n_points       # [1] pixels with a return used in each slope fit
bool[] valid            # true where the slope fit had enough pixels (at least half the window)
bool[] flux_valid       # true where flux and v_mean could be computed
bool[] surface_valid    # true where v_surface could be computed (at least one lag passed)
float32 half_window     # [m] half width of the fitting window (5 mm in the paper)
float32 flux_lag        # [s] time between the two profiles whose difference gives the flux
uint8 geometry          # GEOMETRY_PLANAR or GEOMETRY_AXISYMMETRIC
