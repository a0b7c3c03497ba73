# The 2D scene of the speed comparison with LAMMPS (issue 5): the pile of the LAMMPS
# deck ../shared/peers/lammps/in.pile2d.* (the paper's model, pair gran/hooke/history)
# on a base of half width 80 d (d = 0.5 mm, R = 40 mm), as launch_configs/paper_2d.yaml
# but with the deck's fill (a triangle of height 55 d) and the deck's step:
# dt = t_col / 50 of two largest grains = 4.454e-4 sqrt(d/g) = 3.18 us. heapflow's
# dt_over_tcol counts in the collision time of its lightest pair (two smallest disks,
# m_eff = 0.25 m: t_col = 0.01579 sqrt(d/g)), hence 0.02821.
#   heapflow bench launch_configs/bench_2d.yaml --steps 20000 --threads 1|2
# Units: mm, s, Hz; k_n in m g / d.
heapflow_sim:
  ros__parameters:
    dimension: 2
    seed: 1
    duration_s: 5.0
    grain: {diameter_mm: 0.5, size_ratio: 0.7071, density_g_cm3: 3.9}
    contact: {k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}
    integrator: {dt_over_tcol: 0.02821}   # = the deck's dt, see above
    base: {enabled: true, radius_mm: 40.0}
    pile: {fill_slope: 0.69, packing_fraction: 0.65}   # the deck's triangle and lattice
    vibration: {amplitude_mm: 0.04, frequency_hz: 200.0, ramp_s: 0.25}
    profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0}
    grains_topic_rate_hz: 0.0
    velocity_profile: {enabled: false}   # LAMMPS computes no such profiles
