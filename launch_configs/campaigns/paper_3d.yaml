# The paper's 3D pile (Tsuji, Otsuki & Katsuragi, PRE 99, 062902, 2019, Sec. II B) at
# A = 0.04 mm, f = 200 Hz, e = 0.8, scaled down to a disk of R = 12.5 mm (25 d; the
# paper's is 40 mm = 80 d, ~5e5 spheres; the cone's volume goes as R^3), so that 5 seeds
# run on a 2-core machine in a few hours. 2 s of vibration.
# The analysis positions and windows scale with the disk (R / 40 mm); mu is held at
# the paper's 3D value, 0.35. The paper-size pile is launch_configs/paper_3d.yaml, run
# once with `heapflow sim --checkpoint-every` (docs/reproduction.md).
campaign:
  scene: ../paper_3d.yaml
  set:
    base.radius_mm: 12.5
    duration_s: 2.0
  seeds: 5
  analysis: {mu: paper}
