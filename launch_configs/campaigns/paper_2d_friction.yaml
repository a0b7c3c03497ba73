# The grains' contact friction mu_m (Eq. 7; the paper's 0.8), one value at a time, at the
# base condition (A = 0.04 mm, f = 200 Hz, e = 0.8, R = 40 mm), 5 seeds each: how much
# the vibrated pile's bulk friction (mu fitted free) and the static repose follow the
# grains' own friction. A diagnostic of issue 14's mu gap (mu free 0.4-0.5 against the
# paper's 0.28), not a candidate setting: the paper states mu_m = 0.8, and the default
# stays the paper's. The first condition is the default: the same runs, the same ids,
# as the base condition of paper_2d_prep.yaml. Each variant settles its own piles.
# Analysis: the paper's protocol (mu held at 0.28), with mu free reported beside it.
campaign:
  scene: ../paper_2d.yaml
  grid:
    contact.friction: [0.8, 0.4, 0.2]
  seeds: 5
  analysis: {mu: paper}
  x: contact.friction
