# The continuum tier (model: ndt) on the paper's 2D condition: the grains, disk and
# drive of paper_2d.yaml (R = 40 mm, A = 0.04 mm, f = 200 Hz, Gamma = 6.4,
# v_vib = 50.3 mm/s), the pile height h(r, t) evolved by the NDT law (Eq. 1) instead of
# grains. c and mu default to heapflow's DEM fit for these grains (c = 0.048,
# mu = 0.318, docs/analysis.md); set ndt.c / ndt.mu to override. See docs/continuum.md.
# Units: mm, s, Hz; k_n in m g / d (d = grain.diameter_mm).
heapflow_sim:
  ros__parameters:
    dimension: 2
    model: ndt
    seed: 1
    duration_s: 5.0              # simulated time after the ramp, s
    gravity_m_s2: 9.8
    grain: {diameter_mm: 0.5, size_ratio: 0.7071, density_g_cm3: 3.9}   # selects the DEM fit
    contact: {k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}  # selects the DEM fit
    base: {enabled: true, radius_mm: 40.0}   # R = 80 d
    pile: {fill_slope: 0.6}      # the DEM's fill surface; relaxed below mu before the ramp
    vibration: {amplitude_mm: 0.04, frequency_hz: 200.0, ramp_s: 0.25}
    profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0}   # LJ-V7080: r = 0..40 mm, 50 Hz
    ndt: {cell_um: 25.0, max_dt_s: 1.0e-3, roughness_um: 0.0}
    grains_topic_rate_hz: 0.0    # no /grains: the continuum has no grains
