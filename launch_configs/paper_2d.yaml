# The paper's 2D DEM condition (Tsuji, Otsuki & Katsuragi, PRE 99, 062902, 2019,
# Sec. II B): R = 40 mm = 80 d, about 5e3 disks, A = 0.04 mm, f = 200 Hz
# (Gamma = A (2 pi f)^2 / g = 6.4, v_vib = 2 pi f A = 50.3 mm/s), e = 0.8.
# Disks move in the x-z plane, z up, z = 0 at the disk surface.
# Units: mm, s, Hz; k_n in m g / d (d = grain.diameter_mm).
heapflow_sim:
  ros__parameters:
    dimension: 2
    seed: 1
    duration_s: 5.0              # simulated time after the ramp, s
    gravity_m_s2: 9.8
    grain: {diameter_mm: 0.5, size_ratio: 0.7071, density_g_cm3: 3.9}   # d uniform in [d/sqrt2, d]
    contact: {k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}  # k_t = 2/7 k_n, mu_m, e
    integrator: {dt_over_tcol: 0.05}   # dt = t_col / 20
    base: {enabled: true, radius_mm: 40.0}   # R = 80 d
    pile: {fill_slope: 0.6, packing_fraction: 0.75}   # steeper than repose (tan theta_c ~ 0.35)
    vibration: {amplitude_mm: 0.04, frequency_hz: 200.0, ramp_s: 0.25}
    profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0}   # LJ-V7080: r = 0..40 mm, 50 Hz
    grains_topic_rate_hz: 0.0    # /grains output, 0 = off
