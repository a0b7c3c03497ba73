# The model's details that Tsuji, Otsuki & Katsuragi (PRE 99, 062902, 2019) leave open or
# state in words that allow two readings, one at a time against heapflow's default, at
# the base condition (A = 0.04 mm, f = 200 Hz, e = 0.8, R = 40 mm), 5 seeds each:
#   contact.coulomb_normal elastic mu k_n delta as the Coulomb limit (no dashpot term)
#   contact.attraction false      f_n clamped at 0 (no attraction at the end of a contact)
#   grain.body_2d sphere          2D grains with a sphere's mass (d^3) and inertia (m d^2/10)
# The first condition is the default model: the same runs, the same ids, as the base
# condition of paper_2d_vvib.yaml and paper_2d_e.yaml. Each variant settles its own piles.
# The fourth reading, contact.slip_rule: freeze (Eq. 6 read literally), is not swept:
# it creates energy and stops while the pile settles (docs/reproduction.md).
# Analysis: the paper's protocol (mu held at 0.28).
campaign:
  scene: ../paper_2d.yaml
  grid:
    zip:
      contact.coulomb_normal: [total, elastic, total, total]
      contact.attraction: [true, true, false, true]
      grain.body_2d: [disk, disk, disk, sphere]
  seeds: 5
  analysis: {mu: paper}
  x: seed
