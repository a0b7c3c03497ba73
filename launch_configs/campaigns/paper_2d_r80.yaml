# Fig. 5 of Tsuji, Otsuki & Katsuragi (PRE 99, 062902, 2019): the system size. The 2D
# pile on disks of R = 40 and 80 mm at A = 0.04 mm, f = 200 Hz, e = 0.8; 5 seeds each.
# The simulated profiler gets 1 600 pixels at R = 80 mm so that it sees the whole
# radius (800 at 50 um cover 40 mm); the analysis positions are the paper's r = 10,
# 20, 30 mm on both. Analysis: the paper's protocol (mu held at 0.28).
campaign:
  scene: ../paper_2d.yaml
  grid:
    zip:
      base.radius_mm: [40.0, 80.0]
      profiler.pixels: [800, 1600]
  seeds: 5
  analysis: {mu: paper}
