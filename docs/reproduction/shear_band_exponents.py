#!/usr/bin/env python3
"""Tests Eq. (19) beyond one a: regresses log h_s = alpha log h + beta log|grad h| + const
over the profiles of each condition in a campaign's pooled_shear_band.csv (Eq. 19 says
alpha = beta = 1), and says how long h_s is against the fit's window (the upper half of
the profile, depth <= h/2). Needs numpy (the peer venv of tests/common has it).

Usage: shear_band_exponents.py docs/reproduction/CAMPAIGN/pooled_shear_band.csv [d_mm]
"""
import collections
import csv
import sys

import numpy as np


def main(path, d_mm):
    rows = list(csv.DictReader(open(path)))
    by = collections.defaultdict(list)
    for r in rows:
        by[r["condition"]].append(r)
    print("condition | profiles | alpha | beta | median h_s [d] | h_s/(h/2) median | share h_s > h/2")
    for cond, rs in by.items():
        x, h, hs = (np.array([float(r[k]) for r in rs]) for k in ("slope", "h_mm", "h_s_mm"))
        ok = (x > 0) & (h > 0) & (hs > 0)
        a = np.vstack([np.log(h[ok]), np.log(x[ok]), np.ones(ok.sum())]).T
        coef, *_ = np.linalg.lstsq(a, np.log(hs[ok]), rcond=None)
        res = np.log(hs[ok]) - a @ coef
        n = int(ok.sum())
        se = np.sqrt(np.diag(np.linalg.inv(a.T @ a) * (res @ res) / (n - 3)))
        w = hs / (h / 2)
        print(
            f"{cond} | {n} | {coef[0]:.2f} ± {se[0]:.2f} | {coef[1]:.2f} ± {se[1]:.2f} | "
            f"{np.median(hs) / d_mm:.1f} | {np.median(w):.2f} | {np.mean(w > 1):.2f}"
        )


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 0.5)
