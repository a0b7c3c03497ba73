# Validation scene: two grains of d = 0.5 mm collide head-on along x.
# Centres start at x = -/+0.5 mm (0.5 mm gap) at z = 10 mm, closing at 20 mm/s,
# so they touch after 25 ms and separate again after t_col ~ 0.16 ms with a
# speed ratio equal to the restitution e = 0.8 (paper Eq. 11-12).
# Gravity cannot be switched off, but both grains fall alike (about 12 mm in
# 50 ms, with no base to land on) and the contact is horizontal, so gravity does
# not enter the collision.
# The explicit `grains:` list replaces the pile; base.enabled defaults to false.
# Units: mm, mm/s; 2D: the x-z plane, z up.
heapflow_sim:
  ros__parameters:
    dimension: 2
    seed: 1
    duration_s: 0.05             # simulated time, s (no ramp: ramp_s = 0)
    grains_topic_rate_hz: 10000.0   # /grains every 0.1 ms: the collision is resolved in the bag
    grain: {diameter_mm: 0.5}    # d, the unit of k_n
    contact: {k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}  # k_n in m g / d
    integrator: {dt_over_tcol: 0.01}   # fine steps: t_col / 100
    vibration: {amplitude_mm: 0.0, ramp_s: 0.0}
    velocity_profile: {enabled: false}   # no pile to profile
    grains:
      - {x_mm: -0.5, y_mm: 0.0, z_mm: 10.0, vx_mm_s: 10.0, diameter_mm: 0.5}
      - {x_mm: 0.5, y_mm: 0.0, z_mm: 10.0, vx_mm_s: -10.0, diameter_mm: 0.5}
