# One scan of a laser line profiler (simulated by heapflow, or a real KEYENCE LJ-V7080
# republished by a driver). Shaped like sensor_msgs/LaserScan, but the profiler measures
# heights along a straight line instead of ranges over angles. SI units (REP 103).
#
# Pixel p (0-based) lies at x = x_min + p * x_increment along the laser line, which runs
# from the centre of the disk outward; heights[p] is the surface height above the disk
# surface (z = 0) at that pixel. Heights can be negative: the base grains glued to the
# disk give it a texture that dips below z = 0 between them.

# stamp: time of the scan (simulated time in heapflow; the bag's clock starts at the
# start of the vibration ramp). frame_id: the profiler's frame, "profiler".
std_msgs/Header header

float32 x_min           # [m] position of pixel 0 along the line (0 = centre of the disk)
float32 x_increment     # [m] pixel pitch (50e-6 for the LJ-V7080)
float32 scan_time       # [s] time between two scans (0.02 at 50 Hz)
float32 time_increment  # [s] time between two pixels of one scan (0: all at once)
float32 z_min           # [m] lowest height the sensor reports; below is no return
float32 z_max           # [m] highest height the sensor reports; above is no return

float32[] heights       # [m] surface height per pixel (negative below z = 0); NaN = no return
float32[] intensities   # [1] return strength per pixel, 0..1 (0 where heights is NaN)
