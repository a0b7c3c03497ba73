# heapflow default scene: a small 2D pile, quick to run (about 300 disks).
# Everything not given here is the paper's default (docs/scene.md lists all keys).
# Units are physical: mm, s, Hz; k_n is in m g / d (d = grain.diameter_mm,
# m = mass of a grain of diameter d). 2D means disks in the x-z plane, z up,
# z = 0 at the disk surface.
heapflow_sim:
  ros__parameters:
    dimension: 2                 # 2 (disks) or 3 (spheres)
    seed: 1                      # random fill of the pile
    duration_s: 2.0              # simulated time after the ramp, s
    grain: {diameter_mm: 0.5, size_ratio: 0.7071, density_g_cm3: 3.9}
    contact: {k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}  # k_n in m g / d
    integrator: {dt_over_tcol: 0.05}   # dt = t_col / 20, the paper's limit
    base: {enabled: true, radius_mm: 10.0}   # disk radius R = 20 d
    pile: {fill_slope: 0.6, packing_fraction: 0.75}   # fill triangle over the whole base
    vibration: {amplitude_mm: 0.04, frequency_hz: 200.0, ramp_s: 0.25}   # Gamma = 6.4
    profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0}  # covers r = 0..40 mm
    grains_topic_rate_hz: 0.0    # /grains output, 0 = off

# The analysis node (heapflow launch): slope and height by least squares at these
# positions. The paper uses r = 10, 20, 30 mm with r +- 5 mm on R = 40 mm piles; this
# pile has R = 10 mm, so the positions and the window are scaled down with it.
heapflow_analysis:
  ros__parameters:
    positions_mm: [3.0, 5.0, 7.0]   # mm from the disk centre
    half_window_mm: 2.5             # fit over r +- 2.5 mm
