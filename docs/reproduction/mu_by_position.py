#!/usr/bin/env python3
"""Fits Eq. (1) with mu free per analysis position: does one position's v(|grad h|) bend
up at the paper's mu = 0.28 where the pooled fit does not? Reads the campaign store's run
directories (each with run.json and analysis/{fit.json,flow.csv}, as `heapflow campaign
--store` leaves them), takes the estimates the run's own fit used (the paper's times,
valid slope and flux), pools the seeds of each condition, and fits
v = (c v_vib / mu^2) s / (1 - (s/mu)^2) by least squares: mu on a grid of 1e-4 from
just above the largest slope to 3 (3 means no bend: v is linear in s), c linear at each
mu. Pooled over positions it gives back each run's `mu_free` of fit.json. Needs numpy
(the peer venv of tests/common has it).

Usage: mu_by_position.py STORE/RUN_ID...
"""
import collections
import csv
import json
import sys

import numpy as np


def fit_points(run):
    """(v_vib, [(r, |slope|, v)]) of the estimates the run's fit used."""
    fit = json.load(open(f"{run}/analysis/fit.json"))
    times, tol = fit["fit_times_s"], fit["times_tolerance_s"]
    pts = []
    for r in csv.DictReader(open(f"{run}/analysis/flow.csv")):
        if r["flux_valid"] != "1" or r["slope_valid"] != "1" or not r["v_mean_m_s"]:
            continue
        if not any(abs(float(r["t_s"]) - t) <= tol + 1e-9 for t in times):
            continue
        s = abs(float(r["slope"]))
        if s > 0:
            pts.append((float(r["r_m"]), s, float(r["v_mean_m_s"])))
    return fit["v_vib"], pts


def fit_free(sv, v_vib):
    """(mu, c) of the least-squares fit with mu free."""
    s, v = (np.array(x) for x in zip(*sv))
    best = None
    for mu in np.arange(s.max() + 1e-4, 3.0, 1e-4):
        g = v_vib / mu**2 * s / (1 - (s / mu) ** 2)
        c = (g @ v) / (g @ g)
        rss = ((v - c * g) ** 2).sum()
        if best is None or rss < best[0]:
            best = (rss, mu, c)
    return best[1], best[2]


def main(runs):
    by = collections.defaultdict(list)
    for run in runs:
        meta = json.load(open(f"{run}/run.json"))
        cond = " ".join(f"{k}={v}" for k, v in meta["condition"]) or "(default)"
        by[cond].append(fit_points(run))
    print("condition | seeds | r [mm] | points | largest slope | mu free | c")
    for cond, fits in by.items():
        v_vib = fits[0][0]
        pts = [p for _, ps in fits for p in ps]
        groups = [("all", pts)] + [
            (f"{r * 1e3:.0f}", [p for p in pts if p[0] == r]) for r in sorted({p[0] for p in pts})
        ]
        for name, ps in groups:
            sv = [(s, v) for _, s, v in ps]
            mu, c = fit_free(sv, v_vib)
            print(f"{cond} | {len(fits)} | {name} | {len(sv)} | {max(s for s, _ in sv):.3f} | {mu:.3f} | {c:.3f}")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
