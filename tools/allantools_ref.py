#!/usr/bin/env python3
"""Reference Allan deviations from allantools for railnav's metrics tests.

Generates a seeded sequence (white noise + random walk + a slow sinusoid, in
metres, as a position-error sequence sampled every 0.625 m) and computes
allantools.adev and allantools.oadev with data_type='freq', rate = 1/spacing,
taus = m * spacing. The Rust test tests/metrics_allantools.rs reads the JSON
and compares railnav::metrics::stats::{adev, oadev} (rel. tol 1e-10).

Usage (allantools is not a project dependency; use a throw-away venv):
    python3 -m venv /tmp/at && /tmp/at/bin/pip install allantools numpy
    /tmp/at/bin/python tools/allantools_ref.py > tests/data/allantools_ref.json
"""
import json
import sys

import allantools
import numpy as np

SEED = 20191204
N = 2000
SPACING_M = 0.625
MS = [1, 2, 3, 4, 8, 16, 50, 100, 333, 999]


def main():
    rng = np.random.default_rng(SEED)
    white = rng.normal(0.0, 0.2e-3, N)
    walk = np.cumsum(rng.normal(0.0, 0.02e-3, N))
    s = np.arange(N) * SPACING_M
    slow = 1.0e-3 * np.sin(2.0 * np.pi * s / 400.0)
    y = white + walk + slow
    rate = 1.0 / SPACING_M
    taus = [m * SPACING_M for m in MS]
    t_a, ad, _, n_a = allantools.adev(y, rate=rate, data_type="freq", taus=taus)
    t_o, od, _, n_o = allantools.oadev(y, rate=rate, data_type="freq", taus=taus)
    out = {
        "generator": "tools/allantools_ref.py",
        "allantools_version": allantools.__version__ if hasattr(allantools, "__version__") else "unknown",
        "seed": SEED,
        "spacing_m": SPACING_M,
        "y": [float(v) for v in y],
        "adev": [{"m": int(round(t / SPACING_M)), "tau_m": float(t), "dev": float(d), "n": int(n)}
                 for t, d, n in zip(t_a, ad, n_a)],
        "oadev": [{"m": int(round(t / SPACING_M)), "tau_m": float(t), "dev": float(d), "n": int(n)}
                  for t, d, n in zip(t_o, od, n_o)],
    }
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
