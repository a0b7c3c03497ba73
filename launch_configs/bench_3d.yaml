# The 3D scene of the speed comparison with LAMMPS (issue 5): the cone of the LAMMPS
# deck ../shared/peers/lammps/in.pile3d.* (the paper's model, pair gran/hooke/history),
# on a disk of radius 37 d (d = 0.5 mm, R = 18.5 mm), about 4e4 spheres: the paper's 3D
# pile (R = 80 d, ~5e5 spheres) scaled down to run in minutes.
#
# The step is the deck's, dt = t_col / 50 of two largest grains = 4.454e-4 sqrt(d/g)
# = 3.18 us. heapflow's dt_over_tcol counts in the collision time of its lightest pair
# (two smallest spheres, m_eff = 0.177 m: t_col = 0.01331 sqrt(d/g)), hence 0.03346,
# so both codes take the same steps. Benchmark it with
#   heapflow bench launch_configs/bench_3d.yaml --steps 2000 --threads 1|2
# (the first bench settles the pile once and caches it).
# Settling as the deck's in.pile3d.setup: a fixed 25 sqrt(d/g) = 0.179 s from the fill,
# after which its spheres still move (kinetic energy ~8e-4 m g d per grain at the end),
# hence min_settle_s = 0.179 and settle_ke = 1 (the largest accepted: any pile counts as
# settled once min_settle_s has passed) instead of the quiet-pile defaults.
# Units: mm, s, Hz; k_n in m g / d.
heapflow_sim:
  ros__parameters:
    dimension: 3
    seed: 1
    duration_s: 5.0
    grain: {diameter_mm: 0.5, size_ratio: 0.7071, density_g_cm3: 3.9}
    contact: {k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}
    integrator: {dt_over_tcol: 0.03346}   # = the deck's dt, see above
    base: {enabled: true, radius_mm: 18.5}   # R = 37 d, as the deck
    pile: {fill_slope: 0.55, packing_fraction: 0.48, min_settle_s: 0.179, settle_ke: 1.0}   # the deck's cone: H = 20.35 d
    vibration: {amplitude_mm: 0.04, frequency_hz: 200.0, ramp_s: 0.25}
    profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0}
    grains_topic_rate_hz: 0.0
    velocity_profile: {enabled: false}   # LAMMPS computes no such profiles
