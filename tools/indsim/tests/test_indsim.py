"""indsim: the independent simulator's own physics, then railnav on its data.

Cheap for CI (about 30-60 s): a 3.9-minute survey ('short': 220 m out over a
clothoid into the R 1000 m arc with cant, on a vertical curve, pulled back),
generated here, processed by the railnav binary (RAILNAV_BIN, else
target/release or target/debug) in both modes, scored by `railnav report`.
"""
import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
import indsim as I  # noqa: E402


@pytest.fixture(scope="module")
def survey():
    return I.Survey(I.scenario("short"))


def test_wgs84_closed_forms():
    # Somigliana: equator and pole values of WGS84 normal gravity
    assert abs(I.normal_gravity(np.array(0.0), np.array(0.0)) - 9.7803253359) < 1e-10
    assert abs(I.normal_gravity(np.array(math.pi / 2), np.array(0.0)) - 9.8321849378) < 1e-9
    # height term: free-air gradient about 3.086e-6 1/s^2
    d = I.normal_gravity(np.array(0.8), np.array(0.0)) - I.normal_gravity(np.array(0.8), np.array(100.0))
    assert abs(d / 100.0 - 3.086e-6) < 5e-9
    # geodetic <-> ECEF round trip at 1e-12 rad / 1e-6 m
    lat, lon, h = np.array([0.82, -0.3]), np.array([0.145, 2.0]), np.array([520.0, -30.0])
    la, lo, hh = I.ecef_to_geodetic(I.geodetic_to_ecef(lat, lon, h))
    assert np.max(np.abs(la - lat)) < 1e-13 and np.max(np.abs(lo - lon)) < 1e-13
    assert np.max(np.abs(hh - h)) < 1e-6
    # C_n^e columns: orthonormal, D = -(ellipsoid normal)
    c = I.c_ne(np.array(0.82), np.array(0.145))
    assert np.allclose(c.T @ c, np.eye(3), atol=1e-15)
    up = np.array([math.cos(0.82) * math.cos(0.145), math.cos(0.82) * math.sin(0.145), math.sin(0.82)])
    assert np.allclose(c[:, 2], -up, atol=1e-15)


def test_kinematics_are_consistent_derivatives(survey):
    """v = dr/dt, a = dv/dt, w_eb^b from dC_b^e/dt (central differences,
    away from the geometry breakpoints)."""
    t = np.array([22.0, 30.5, 45.3, 70.1, 95.7, 118.2, 140.9, 171.3])
    h = 1e-3
    k0, kp, km = survey.kin(t), survey.kin(t + h), survey.kin(t - h)
    # positions ~6e6 m: rounding of the central difference ~1e-6 m/s
    assert np.max(np.abs((kp["r_e"] - km["r_e"]) / (2 * h) - k0["v_e"])) < 3e-6
    h = 1e-4  # body rocking up to 3 Hz: truncation h^2/6 |d3/dt3| ~ 1e-8
    kp, km = survey.kin(t + h), survey.kin(t - h)
    assert np.max(np.abs((kp["v_e"] - km["v_e"]) / (2 * h) - k0["a_e"])) < 5e-8
    dC = (kp["c_be"] - km["c_be"]) / (2 * h)
    W = np.einsum("nji,njk->nik", k0["c_be"], dC)
    w = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1)
    assert np.max(np.abs(w - k0["w_eb_b"])) < 1e-8
    assert np.max(np.abs(k0["w_eb_b"][:, 2])) > 1e-3  # in the curve: a real yaw rate


def test_contact_point_moves_along_the_rail(survey):
    """The wheel contact point (IMU + C_b^e l_w) moves along the rail tangent
    only, also while the body rocks; the IMU itself does not (body motion)."""
    t = np.linspace(21.0, 200.0, 300)
    k = survey.kin(t, lever=survey.l_w)
    g = survey.route.eval(k["u"])
    tan_e = np.einsum("ij,nj->ni", survey.c_n0e, g["dp"])
    tan_e /= np.linalg.norm(tan_e, axis=1)[:, None]
    assert np.max(np.abs(k["ud"])) > 2.0
    assert np.max(np.linalg.norm(np.cross(tan_e, k["v_e"]), axis=1)) < 1e-12
    # the IMU centre: body rocking gives a mm/s-level NHC violation
    ki = survey.kin(t)
    off = np.linalg.norm(np.cross(tan_e, ki["v_e"] + np.einsum(
        "nij,nj->ni", ki["c_be"], np.cross(ki["w_eb_b"], survey.l_w))), axis=1)
    assert np.max(off) < 1e-12  # rigid-body velocity transfer IMU -> contact point
    assert np.max(np.linalg.norm(np.cross(tan_e, ki["v_e"]), axis=1)) > 1e-4


@pytest.mark.parametrize("start", [15.0, 60.0])
def test_selfcheck_own_strapdown_closes(start):
    """Errors off: indsim's increments through its own ECI strapdown close to
    the truth at the micrometre level over 30 s (start ramp + vertical-curve
    end with its rate jump; clothoid + arc with cant)."""
    r = I.selfcheck("short", start, 30.0, quiet=True)
    assert r["distance_m"] > 40.0
    assert r["max_3d_mm"] < 0.01, r


PLAY = [(1, 0.5e-3, 0.7, 0.4), (1, 0.3e-3, 9.0, 2.0), (2, 0.1e-3, 0.55, 1.0), (2, 0.05e-3, 4.0, 3.0)]


def test_selfcheck_closes_with_trolley_play():
    """The play (translation off the contact point along the horizontal
    normal and down, down to 0.55 m wavelength) enters position, velocity and
    acceleration consistently: the own strapdown still closes over the
    clothoid into the arc."""
    r = I.selfcheck("short", 60.0, 30.0, quiet=True, overrides=dict(play=PLAY))
    assert r["max_3d_mm"] < 0.01, r


def test_play_moves_the_trolley_off_the_contact_point():
    """With play the lever-arm point moves off the rail by the stated
    displacement (against the route evaluated independently), and its
    velocity across the tangent is speed x d(play)/du."""
    sc = I.scenario("short")
    sc["play"] = PLAY
    sv, s0 = I.Survey(sc), I.Survey(I.scenario("short"))
    t = np.linspace(40.0, 90.0, 400)
    k, k0 = sv.kin(t, lever=sv.l_w), s0.kin(t, lever=s0.l_w)
    g = sv.route.eval(k["u"])
    n_h = np.stack([-np.sin(g["psi"]), np.cos(g["psi"]), 0 * g["psi"]], -1)
    off = np.einsum("ij,ni->nj", sv.c_n0e, k["r_e"] - k0["r_e"])  # n0 frame
    dy = sum(a * np.sin(2 * math.pi / lam * k["u"] + p) for ax, a, lam, p in PLAY if ax == 1)
    dz = sum(a * np.sin(2 * math.pi / lam * k["u"] + p) for ax, a, lam, p in PLAY if ax == 2)
    # ECEF coordinates of 6e6 m: differences round at ~1e-9 m
    assert np.max(np.abs(np.sum(off * n_h, -1) - dy)) < 1e-8
    assert np.max(np.abs(off[:, 2] - dz)) < 1e-8
    dvy = np.sum(np.einsum("ij,ni->nj", sv.c_n0e, k["v_e"] - k0["v_e"]) * n_h, -1)
    dyd = sum(a * 2 * math.pi / lam * np.cos(2 * math.pi / lam * k["u"] + p) for ax, a, lam, p in PLAY if ax == 1)
    assert np.max(np.abs(dvy - k["ud"] * dyd)) < 1e-6 * np.max(np.abs(k["ud"] * dyd)) + 1e-9


def test_play_spectrum_has_the_stated_rms_and_band():
    spec = dict(lateral_rms_m=0.3e-3, vertical_rms_m=0.05e-3, wavelength_min_m=0.5,
                wavelength_max_m=15.0, components=10, slope=0.5)
    play = I.play_spectrum(spec, np.random.default_rng(5))
    for axis, rms in ((1, 0.3e-3), (2, 0.05e-3)):
        comps = [c for c in play if c[0] == axis]
        assert len(comps) == 10
        assert all(0.5 <= c[2] <= 15.0 for c in comps)
        u = np.linspace(0.0, 20000.0, 400001)
        d = sum(a * np.sin(2 * math.pi / lam * u + p) for _, a, lam, p in comps)
        assert abs(np.sqrt(np.mean(d * d)) / rms - 1.0) < 0.03


def _report(d, **kw):
    return I.run_railnav(d, **kw)


@pytest.fixture(scope="module")
def perfect_dir(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("perfect"))
    I.generate(d, "short", seed=1, perfect=True, quiet=True)
    # error-free data has no time-correlated GNSS error: the white GNSS model
    # (gnsscorrtime 0, as KF-GINS) is the one that matches it; these tests
    # check the conventions at the micrometre level (railnav's default of
    # 60 s de-weights the fixes across the track once the baseline exceeds a
    # minute or so, and leaves the initial errors of a 3.5 min survey partly
    # uncorrected: smoothed RMS 0.025 / 0.039 mm lateral / vertical).
    for c in ("config_nhc.yaml", "config_gnss_ins.yaml"):
        with open(os.path.join(d, c), "a") as f:
            f.write("gnsscorrtime: 0\n")
    return d


@pytest.fixture(scope="module")
def noisy_dir(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("noisy"))
    I.generate(d, "short", seed=3, perfect=False, quiet=True)
    return d


def test_railnav_closes_on_perfect_independent_data(perfect_dir):
    """Readers and conventions (IMU increments FRD/TAB, 13-column GNSS,
    lever arms, 12-decimal truth, yaw in [0, 360), 2 ms time offset): on
    error-free data the smoothed solution sits on the truth."""
    res = _report(perfect_dir)
    for m in ("nhc", "gnss_ins"):
        assert res["counters"][m]["gnss_pos"]["rej"] == 0
        for ax in ("lateral", "vertical"):
            s = res[f"{m}_smoothed"][ax]
            assert s["rms_mm"] < 0.03, (m, ax, s)
            assert s["sigma1_5m_mm"] < 0.01, (m, ax, s)


def test_install_angle_convention(perfect_dir, tmp_path):
    """Perfect IMU, GNSS de-weighted to 0.5 m: the NHC carries the solution.
    The scenario's installangle (C_b^t = Rz Ry Rx of the IMU w.r.t. the
    trolley) must fit far better than its negation."""
    import shutil

    d = str(tmp_path / "nhcconv")
    shutil.copytree(perfect_dir, d, ignore=shutil.ignore_patterns("out_*", "report"))
    g = np.loadtxt(os.path.join(d, "gnss.txt"))
    g[:, 7:10] = 0.5
    np.savetxt(os.path.join(d, "gnss.txt"), g, fmt=["%.3f", "%.12f", "%.12f"] + ["%.5f"] * 10)
    txt = open(os.path.join(d, "config_nhc.yaml")).read()
    ia = [float(x) for x in txt.split("installangle: [")[1].split("]")[0].split(",")]
    neg = txt.replace(txt.split("installangle:")[1].split("\n")[0],
                      " [ " + ", ".join(f"{-x:.4f}" for x in ia) + " ]").replace("out_nhc", "out_neg")
    open(os.path.join(d, "config_neg.yaml"), "w").write(neg)
    good = _report(d, modes=("nhc",))["nhc_smoothed"]
    bad = _report(d, modes=("neg",))["neg_smoothed"]
    for ax in ("lateral", "vertical"):
        assert good[ax]["sigma1_5m_mm"] < 0.5, good
        assert bad[ax]["sigma1_5m_mm"] > 10 * good[ax]["sigma1_5m_mm"], (good, bad)


def test_railnav_accuracy_on_noisy_independent_data(noisy_dir):
    """Navigation-grade IMU errors, RTK white + Gauss-Markov errors: loose
    bounds around what railnav gives (0.33/0.39 mm sigma1, 0.23/0.27 mm ADEV
    smoothed NHC at ea87487) -- a regression or a convention break fails."""
    res = _report(noisy_dir)
    for m in ("nhc", "gnss_ins"):
        c = res["counters"][m]
        assert c["gnss_pos"]["acc"] > 200 and c["gnss_pos"]["rej"] <= 2, c
        for ax in ("lateral", "vertical"):
            f, s = res[f"{m}_filter"][ax], res[f"{m}_smoothed"][ax]
            assert f["rms_mm"] < 40 and s["rms_mm"] < 40, (m, ax, f, s)
            assert f["sigma1_5m_mm"] < 3.0, (m, ax, f)
            assert s["sigma1_5m_mm"] < 0.6, (m, ax, s)
            assert s["adev_5m_mm"] < 0.45, (m, ax, s)
            assert s["sigma1_5m_mm"] < f["sigma1_5m_mm"], (m, ax, f, s)  # smoother helps
    assert res["counters"]["nhc"]["nhc"]["acc"] > 1500
    assert res["counters"]["nhc"]["nhc"]["rej"] == 0


def test_report_metrics_match_an_independent_implementation(noisy_dir):
    """railnav report's sigma1(5 m), ADEV(5 m) and RMS against relacc.py
    (paper eq. 2 and 14 written here, without railnav's metrics code)."""
    import relacc

    res = _report(noisy_dir, modes=("nhc",))
    for kind in ("filter", "smoothed"):
        mine = relacc.relacc(os.path.join(noisy_dir, "out_nhc", f"railnav_{kind}.nav"),
                             os.path.join(noisy_dir, "truth.nav"))
        assert mine["passes"] == 2
        for ax in ("lateral", "vertical"):
            r, m = res[f"nhc_{kind}"][ax], mine[ax]
            assert abs(r["rms_mm"] - m["rms_mm"]) < 0.03 * m["rms_mm"], (kind, ax, r, m)
            assert abs(r["sigma1_5m_mm"] - m["sigma1_mm"]) < 0.05 * m["sigma1_mm"], (kind, ax, r, m)
            assert abs(r["adev_5m_mm"] - m["adev_mm"]) < 0.05 * m["adev_mm"], (kind, ax, r, m)


# fixed-lag at railnav's defaults against the full RTS: the lag plus blend
# plus one block at the end equals the RTS by construction (the final flush)
FLUSH_S = 300.0 + 60.0 + 1.0


def _smoother_configs(d):
    """config_rts.yaml / config_fl.yaml: the NHC config with `smoother: rts`
    and with `smoother: fixed_lag` at the default lag (no `fixedlag` key)."""
    txt = open(os.path.join(d, "config_nhc.yaml")).read()
    assert "fixedlag" not in txt
    for label, kind in (("rts", "rts"), ("fl", "fixed_lag")):
        t = txt.replace('outputpath: "out_nhc"', f'outputpath: "out_{label}"')
        t = t.replace("smoother: rts", f"smoother: {kind}")
        assert f"smoother: {kind}" in t and f"out_{label}" in t
        open(os.path.join(d, f"config_{label}.yaml"), "w").write(t)


def _truncated(path, t_end, out):
    rows = np.loadtxt(path)
    np.savetxt(out, rows[rows[:, 1] <= t_end], fmt=["%d"] + ["%.12f"] * (rows.shape[1] - 1))
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_default_fixed_lag_is_within_10_percent_of_rts(tmp_path, seed):
    """railnav's live smoother (fixed lag, default lag and blend) on
    independent data: sigma1(5 m) and ADEV(5 m), lateral and vertical,
    within 10 % of the full RTS over the whole 'envelope' survey (10 min,
    one 600 m round trip); before the final flush a regression bound (1.2).
    Measured worst ratio, whole (before the flush): seed 1 1.004 (1.03),
    seed 2 1.062 (1.139, vertical ADEV), seed 3 1.013 (1.065)."""
    import subprocess

    d = str(tmp_path / f"env{seed}")
    I.generate(d, "envelope", seed=seed, perfect=False, quiet=True)
    _smoother_configs(d)
    res = _report(d, modes=("rts", "fl"))
    # before the flush: the same outputs cut at (last epoch - lag - blend - block)
    fl = os.path.join(d, "out_fl", "railnav_smoothed.nav")
    t_end = np.loadtxt(fl, usecols=[1])[-1] - FLUSH_S
    t0 = np.loadtxt(fl, usecols=[1], max_rows=1)
    assert t_end - t0 > 200.0, "survey too short for the lag to matter"
    cut = [_truncated(os.path.join(d, f"out_{m}", "railnav_smoothed.nav"), t_end,
                      os.path.join(d, f"cut_{m}.nav")) for m in ("rts", "fl")]
    cmd = [I.find_railnav(), "report", "--truth", "truth.nav", "--out", "report_cut", "--no-plots",
           "--est", cut[0], "--label", "rts", "--est", cut[1], "--label", "fl"]
    out = subprocess.run(cmd, cwd=d, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    import json
    rep = json.load(open(os.path.join(d, "report_cut", "report.json")))["modes"]
    early = {m: {ax: dict(sigma1_5m_mm=rep[m][ax]["sigma1_mm"]["5"], adev_5m_mm=rep[m][ax]["adev_mm"]["5"])
                 for ax in ("lateral", "vertical")} for m in ("rts", "fl")}
    worst = 0.0
    for span, fl_r, rts_r in (("whole", res["fl_smoothed"], res["rts_smoothed"]),
                              ("before flush", early["fl"], early["rts"])):
        for ax in ("lateral", "vertical"):
            for k in ("sigma1_5m_mm", "adev_5m_mm"):
                q = fl_r[ax][k] / rts_r[ax][k]
                print(f"seed {seed} {span} {ax} {k}: fixed-lag {fl_r[ax][k]:.4f} RTS {rts_r[ax][k]:.4f} ratio {q:.3f}")
                worst = max(worst, q)
                bound = 1.10 if span == "whole" else 1.2
                assert q <= bound, (seed, span, ax, k, fl_r[ax], rts_r[ax])
    print(f"seed {seed}: worst ratio {worst:.3f}")
