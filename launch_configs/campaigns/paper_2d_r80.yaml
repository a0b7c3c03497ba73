# Fig. 5 of Tsuji, Otsuki & Katsuragi (PRE 99, 062902, 2019): the system size. The 2D
# pile on disks of R = 40 and 80 mm at A = 0.04 mm, f = 200 Hz, e = 0.8; 5 seeds each.
# The simulated profiler gets 1 600 pixels at R = 80 mm so that it sees the whole
# radius (800 at 50 um cover 40 mm). The analysis positions scale with R, as the
# paper's (Sec. IV C): r = 10, 20, 30 mm at R = 40 mm and 20, 40, 60 mm at R = 80 mm,
# for the flux and the velocity profiles alike. Analysis: the paper's protocol (mu
# held at 0.28).
campaign:
  scene: ../paper_2d.yaml
  grid:
    zip:
      base.radius_mm: [40.0, 80.0]
      profiler.pixels: [800, 1600]
  seeds: 5
  analysis: {mu: paper}
