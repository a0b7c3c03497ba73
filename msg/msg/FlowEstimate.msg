# Flow estimates from one profile scan, at a few analysis positions along the profiler
# line (paper Sec. III). Arrays are indexed by analysis position. SI units (REP 103).

# stamp: the stamp of the ProfileScan analysed (simulated time in heapflow).
std_msgs/Header header

float32[] r             # [m] analysis positions, distance from the disk centre
float32[] slope         # [1] local slope dh/dr by linear least squares over r +- half_window (negative: downhill outward); |grad h| = |slope|
float32[] height        # [m] surface height h at r, from the same least-squares line
uint32[] n_points       # [1] pixels with a return used in each fit
bool[] valid            # true where the fit had enough pixels (at least half the window)
float32 half_window     # [m] half width of the fitting window (5 mm in the paper)
