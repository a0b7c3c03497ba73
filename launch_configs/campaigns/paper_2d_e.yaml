# Fig. 4(c) of Tsuji, Otsuki & Katsuragi (PRE 99, 062902, 2019): c and c0 against the
# restitution coefficient e, at A = 0.04 mm, f = 200 Hz (v_vib = 50.3 mm/s, Gamma = 6.4),
# R = 40 mm; 10 seeds each. e = 0.8 is the base condition of paper_2d_vvib.yaml (the
# same runs, the same ids). Analysis: the paper's protocol (mu held at 0.28).
campaign:
  scene: ../paper_2d.yaml
  grid:
    contact.restitution: [0.7, 0.8, 0.9]
  seeds: 10
  analysis: {mu: paper}
