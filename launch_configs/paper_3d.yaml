# The paper's 3D DEM condition (Tsuji, Otsuki & Katsuragi, PRE 99, 062902, 2019,
# Sec. II B): a cone of spheres on a disk of radius R = 40 mm = 80 d,
# A = 0.04 mm, f = 200 Hz, e = 0.8.
#
# This is about 5e5 spheres: hours to days of wall time. The grain count grows as
# the fill radius cubed (the cone's height grows with its radius), so to scale it
# down shrink the disk and the fill together, e.g.
#   base: {enabled: true, radius_mm: 10.0}    # R = 20 d: ~8e3 spheres
# or keep the disk and fill only its middle:
#   pile: {fill_radius_mm: 10.0}               # must not exceed base.radius_mm
# The profiler sees the laser plane y = 0 through the cone's axis.
# Units: mm, s, Hz; k_n in m g / d (d = grain.diameter_mm); z up, z = 0 at the
# disk surface.
heapflow_sim:
  ros__parameters:
    dimension: 3                 # spheres
    seed: 1
    duration_s: 5.0              # simulated time after the ramp, s
    grain: {diameter_mm: 0.5, size_ratio: 0.7071, density_g_cm3: 3.9}
    contact: {k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}  # k_n in m g / d
    integrator: {dt_over_tcol: 0.05}   # t_col of the smallest pair (m_min = 0.354 m)
    base: {enabled: true, radius_mm: 40.0}   # R = 80 d
    pile: {fill_slope: 0.6, packing_fraction: 0.55}   # cone steeper than repose (tan theta_c ~ 0.40)
    vibration: {amplitude_mm: 0.04, frequency_hz: 200.0, ramp_s: 0.25}
    profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0}
    grains_topic_rate_hz: 0.0    # /grains output, 0 = off
