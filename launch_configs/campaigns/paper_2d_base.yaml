# The vibrated base's grains, one layout at a time against the paper's (fixed grains of
# diameter d placed without gaps, Sec. II B), at the base condition (A = 0.04 mm,
# f = 200 Hz, e = 0.8, R = 40 mm), 5 seeds each:
#   base.grain_diameter_d 0.7071, base.spacing_d 0.7071   smaller base grains (the pile's
#                                  smallest size), touching: a finer, smoother base
#   base.grain_diameter_d 1, base.spacing_d 1.5            the paper's grains with 0.5 d
#                                  gaps, into which the pile's grains sink: a rougher base
# The paper's layout is the default of every other campaign (e.g. paper_2d_prep.yaml's
# first condition, the same run ids); it is not run again here. Each variant settles its
# own piles. Analysis: the paper's protocol (mu held at 0.28).
campaign:
  scene: ../paper_2d.yaml
  grid:
    zip:
      base.grain_diameter_d: [0.7071, 1.0]
      base.spacing_d: [0.7071, 1.5]
  seeds: 5
  analysis: {mu: paper}
  x: seed
