heapflow_sim:
  ros__parameters:
    dimension: 2
    seed: 3
    duration_s: 1.0
    grain: {diameter_mm: 0.5, size_ratio: 0.7071, density_g_cm3: 3.9}
    contact: {k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}
    integrator: {dt_over_tcol: 0.05}
    base: {enabled: true, radius_mm: 8.0}
    pile: {fill_slope: 0.6, packing_fraction: 0.75, max_settle_s: 5.0}
    vibration: {amplitude_mm: 0.04, frequency_hz: 200.0, ramp_s: 0.05}
    profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0}
