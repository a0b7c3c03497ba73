# How the pile is made and brought to vibration, one choice at a time against heapflow's
# default, at the base condition (A = 0.04 mm, f = 200 Hz, e = 0.8, R = 40 mm), 5 seeds
# each. The paper states none of these numbers:
#   pile.fill_slope 0.45          a flatter random fill (default 0.6; repose is ~0.33)
#   pile.packing_fraction 0.65    a looser random fill (default 0.75)
#   vibration.ramp_s 0.5          the ramp of the experiment, 0.5 s (default: the DEM's 0.25 s)
# The first condition is the default: the same runs, the same ids, as the base
# condition of paper_2d_vvib.yaml, paper_2d_e.yaml and paper_2d_model.yaml.
# Analysis: the paper's protocol (mu held at 0.28).
campaign:
  scene: ../paper_2d.yaml
  grid:
    zip:
      pile.fill_slope: [0.6, 0.45, 0.6, 0.6]
      pile.packing_fraction: [0.75, 0.75, 0.65, 0.75]
      vibration.ramp_s: [0.25, 0.25, 0.25, 0.5]
  seeds: 5
  analysis: {mu: paper}
  x: seed
