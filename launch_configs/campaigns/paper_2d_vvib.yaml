# Fig. 4(b) of Tsuji, Otsuki & Katsuragi (PRE 99, 062902, 2019): c against v_vib.
# The paper's 2D pile (R = 40 mm, e = 0.8) vibrated at six (A, f) pairs with
# v_vib = 2 pi f A from 30 to 80 mm/s and Gamma = A (2 pi f)^2 / g from 3.8 to 6.4;
# 10 seeds each. Analysis: the paper's protocol (mu held at 0.28 for c and c0; mu
# fitted free reported beside it). Run: heapflow campaign launch_configs/campaigns/paper_2d_vvib.yaml --out DIR
campaign:
  scene: ../paper_2d.yaml
  grid:
    zip:                                   # (A, f): v_vib [mm/s], Gamma
      vibration.amplitude_mm: [0.02387, 0.04244, 0.04, 0.06366, 0.09284, 0.12732]
      vibration.frequency_hz: [200.0, 150.0, 200.0, 150.0, 120.0, 100.0]
      # v_vib:                  30,     40,     50.3,  60,     70,     80
      # Gamma:                  3.85,   3.85,   6.45,  5.77,   5.38,   5.13
  seeds: 10
  analysis: {mu: paper}
  x: v_vib_mm_s
