# Eq. (18) fitted over a fixed depth, 0 <= z' < 8 d (at most h), instead of the upper
# half of each profile (z' < h/2, the paper's; the default): does h_s's dependence on h,
# and a's on the position, come from a window that grows with h? The base condition
# (A = 0.04 mm, f = 200 Hz, e = 0.8, R = 40 mm), 10 seeds: the same runs, the same ids,
# as the base condition of paper_2d_vvib.yaml. Only the analysis differs.
campaign:
  scene: ../paper_2d.yaml
  seeds: 10
  analysis: {mu: paper, shear_band_depth_d: 8}
  x: seed
