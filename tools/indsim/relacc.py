#!/usr/bin/env python3
"""Independent relative-accuracy figures (paper eq. 2 and eq. 14) of a .nav
estimate against a .nav truth at the same epochs, written without railnav's
metrics code: errors in local NED, lateral/vertical from the truth's travel
direction, passes = runs faster than 0.2 m/s, 0.625 m distance grid per pass,
sigma1(L) from all point pairs L apart (eq. 2, no mean removed), ADEV(L) from
non-overlapping clusters of length L (eq. 14), pooled over passes.

  relacc.py EST.nav TRUTH.nav [L_m=5]
"""
import sys

import numpy as np

A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)
D2R = np.pi / 180


def load(p):
    return np.loadtxt(p, usecols=range(11))


def relacc(est_path, truth_path, L=5.0, step=0.625, vmin=0.2):
    e, t = load(est_path), load(truth_path)
    # common epochs (both at the IMU epochs)
    te = np.round(e[:, 1] * 1000).astype(np.int64)
    tt = np.round(t[:, 1] * 1000).astype(np.int64)
    _, ie, it = np.intersect1d(te, tt, return_indices=True)
    e, t = e[ie], t[it]
    lat = t[:, 2] * D2R
    s2 = np.sin(lat) ** 2
    rm = A * (1 - E2) / (1 - E2 * s2) ** 1.5 + t[:, 4]
    rn = A / np.sqrt(1 - E2 * s2) + t[:, 4]
    dn = (e[:, 2] - t[:, 2]) * D2R * rm
    de = (e[:, 3] - t[:, 3]) * D2R * rn * np.cos(lat)
    du = e[:, 4] - t[:, 4]
    vn, ve = t[:, 5], t[:, 6]
    sp = np.hypot(vn, ve)
    chi = np.arctan2(ve, vn)
    lateral = -np.sin(chi) * dn + np.cos(chi) * de
    err = {"lateral": lateral, "vertical": du}
    moving = sp >= vmin
    # passes: contiguous moving runs
    edges = np.flatnonzero(np.diff(moving.astype(int)))
    starts = list(np.flatnonzero(moving[:1])) + list(edges[~moving[edges]] + 1)
    ends = list(edges[moving[edges]] + 1) + ([len(moving)] if moving[-1] else [])
    m = int(round(L / step))
    out = {}
    for ax, x in err.items():
        s1_sum, s1_n, av_sum, av_n, rms_sum, rms_n = 0.0, 0, 0.0, 0, 0.0, 0
        for a, b in zip(starts, ends):
            dt = np.diff(t[a:b, 1], prepend=t[a, 1])
            dist = np.cumsum(sp[a:b] * dt)
            if dist[-1] < 4 * L:
                continue
            g = np.arange(0.0, dist[-1], step)
            y = np.interp(g, dist, x[a:b])
            d = y[m:] - y[:-m]
            s1_sum += np.sum(d * d)
            s1_n += len(d)
            nc = len(y) // m
            cm = y[: nc * m].reshape(nc, m).mean(axis=1)
            av_sum += np.sum(np.diff(cm) ** 2)
            av_n += nc - 1
            rms_sum += np.sum(y * y)
            rms_n += len(y)
        out[ax] = dict(rms_mm=np.sqrt(rms_sum / rms_n) * 1e3,
                       sigma1_mm=np.sqrt(s1_sum / (s1_n - 1)) * 1e3,
                       adev_mm=np.sqrt(av_sum / (2 * (av_n - 1))) * 1e3)
    out["passes"] = sum(1 for a, b in zip(starts, ends))
    return out


if __name__ == "__main__":
    L = float(sys.argv[3]) if len(sys.argv) > 3 else 5.0
    r = relacc(sys.argv[1], sys.argv[2], L)
    print(f"passes {r['passes']}")
    for ax in ("lateral", "vertical"):
        v = r[ax]
        print(f"{ax:<9} rms {v['rms_mm']:.3f} mm  sigma1({L:g} m) {v['sigma1_mm']:.3f} mm  adev({L:g} m) {v['adev_mm']:.3f} mm")
