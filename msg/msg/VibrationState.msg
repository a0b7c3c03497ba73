# State of the vibrating disk (the base), z_b(s) = ramp(s) * A * sin(2 pi f s), where s is
# the time since the start of the ramp (the bag clock; the paper's t = s - ramp duration).
# SI units (REP 103).

# stamp: simulated time on the bag's clock (0 at the start of the vibration ramp).
std_msgs/Header header

float64 t               # [s] the paper's time: 0 at the end of the ramp, negative during it
float64 amplitude       # [m] A, the amplitude the base is driven to (after the ramp)
float64 frequency       # [Hz] f
float64 gamma           # [1] dimensionless acceleration A (2 pi f)^2 / g
float64 v_vib           # [m/s] maximum vibration velocity A 2 pi f
float64 ramp            # [1] ramp factor 0..1 applied to A (1 after the ramp)
float64 displacement    # [m] base displacement z_b(t)
float64 velocity        # [m/s] base velocity dz_b/dt
float64 phase           # [rad] vibration phase 2 pi f (time since the start of the ramp), wrapped to [0, 2 pi)
uint32 grains_on_disk   # [1] free grains still on the disk
uint32 grains_removed   # [1] grains that left the disk (r > R) since the start of the run
