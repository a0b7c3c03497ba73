# Internal velocity profiles of a DEM pile (paper Sec. IV B): the down-slope velocity of
# the grains against depth below the surface, at each analysis position, averaged over
# every simulation step between two profile frames (not a snapshot). SI units.
#
# Position k's bins are bins [k * n_bins, (k + 1) * n_bins) of the flat arrays.

# stamp: simulated time at the end of the averaging interval.
std_msgs/Header header

float32[] r             # [m] analysis positions
float32[] height        # [m] surface height h at each position (time-averaged, from the grains)
float32 half_width      # [m] half width in r of the column sampled at each position
float32 bin_size        # [m] depth bin size
uint32 n_bins           # [1] depth bins per position
float32[] depth         # [m] z' = h - z at the centre of each bin (flat, positions x bins)
float32[] v_t           # [m/s] mean radial (down-slope) velocity in each bin; NaN where empty
float32[] occupancy     # [1] mean number of grain centres in each bin per step
float32 interval        # [s] simulated time averaged over
uint32 steps            # [1] simulation steps averaged over
