//! Versines on chords and the chord-based irregularity indicators
//! (paper eq. 7–8, Table 1), on a uniform chainage grid.
//!
//! Sign conventions (both channels: "point minus chord"):
//! - vertical: v = u(i) − chord height at i (u = up): positive when the point
//!   lies above the chord (a crest);
//! - horizontal: v = signed horizontal distance of the point from the chord
//!   line, positive to the RIGHT of the chord direction (increasing chainage).
//!
//! For a curve with slope derivative κ (vertical: d(grade)/ds, positive sag;
//! horizontal: dψ/ds, positive turning right) the versine of a point at
//! distance a from the chord start on a chord C is −κ·a·(C − a)/2 to first
//! order; the exact value on a circle is the sagitta (tests).

/// Vertical versine of grid point `i` on the chord `i0`–`i1` (`up` heights).
#[inline]
pub fn versine_vertical(up: &[f64], i0: usize, i1: usize, i: usize) -> f64 {
    let w = (i - i0) as f64 / (i1 - i0) as f64;
    up[i] - (up[i0] + w * (up[i1] - up[i0]))
}

/// Horizontal versine of grid point `i` on the chord `i0`–`i1`: signed
/// distance from the chord line, positive to the right. `ne` = (north, east).
#[inline]
pub fn versine_horizontal(ne: &[[f64; 2]], i0: usize, i1: usize, i: usize) -> f64 {
    let d = [ne[i1][0] - ne[i0][0], ne[i1][1] - ne[i0][1]];
    let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
    if len == 0.0 {
        return 0.0;
    }
    let p = [ne[i][0] - ne[i0][0], ne[i][1] - ne[i0][1]];
    // right normal of (dN, dE) in NE coordinates: (−dE, dN)/|d|
    (-d[1] * p[0] + d[0] * p[1]) / len
}

/// Chord indicator geometry in grid steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChordSpec {
    /// Chord length in steps (30 m → 48 at 0.625 m).
    pub chord: usize,
    /// Monitoring-point spacing in steps (5 m → 8); divides `chord`, even.
    pub spacing: usize,
}

impl ChordSpec {
    /// From metres; `None` if not whole, even-spaced multiples of the grid.
    pub fn from_m(chord_m: f64, spacing_m: f64, grid_m: f64) -> Option<Self> {
        let c = crate::metrics::stats::scale_steps(chord_m, grid_m)?;
        let s = crate::metrics::stats::scale_steps(spacing_m, grid_m)?;
        (c % s == 0 && s % 2 == 0 && c >= s).then_some(Self {
            chord: c,
            spacing: s,
        })
    }
}

/// ΔV series (eq. 7–8 generalised to every pair of adjacent monitoring
/// points on every chord position).
///
/// For a chord starting at grid point j, the monitoring points are
/// j, j+S, …, j+C; `dev(j, j+C, i)` is the versine difference (measured −
/// design) of point i, which is zero at the chord ends by construction. The
/// indicator of the pair (a, a+S) is |dev(a) − dev(a+S)| and is attributed to
/// the pair's mid point a + S/2. The series holds, at each grid point, the
/// largest indicator attributed to it (`None` where no complete chord covers
/// the point). For C = 30 m, S = 5 m the pair (P9, P17) of paper Fig. 2 is the
/// pair k = 1 of the chord P1–P49.
pub fn delta_v_series(
    n: usize,
    spec: ChordSpec,
    dev: impl Fn(usize, usize, usize) -> f64,
) -> Vec<Option<f64>> {
    let mut out = vec![None; n];
    let (c, s) = (spec.chord, spec.spacing);
    if n <= c {
        return out;
    }
    for j in 0..n - c {
        let i1 = j + c;
        let mut prev = 0.0; // dev at chord start
        for k in 0..c / s {
            let b = j + (k + 1) * s;
            let cur = if b == i1 { 0.0 } else { dev(j, i1, b) };
            let v = (prev - cur).abs();
            let mid = j + k * s + s / 2;
            let slot = &mut out[mid];
            if slot.is_none_or(|x: f64| v > x) {
                *slot = Some(v);
            }
            prev = cur;
        }
    }
    out
}

/// ΔV at one grid point `mid` (the value [`delta_v_series`] holds there),
/// without allocation: the largest |dev(a) − dev(a+S)| over the pairs whose
/// mid point is `mid`, on every chord that fits in 0..n.
pub fn delta_v_at(
    n: usize,
    spec: ChordSpec,
    mid: usize,
    dev: impl Fn(usize, usize, usize) -> f64,
) -> Option<f64> {
    let (c, s) = (spec.chord, spec.spacing);
    let mut best: Option<f64> = None;
    for k in 0..c / s {
        let off = k * s + s / 2;
        if mid < off || mid - off + c >= n {
            continue;
        }
        let j = mid - off;
        let (a, b) = (j + k * s, j + (k + 1) * s);
        let da = if a == j { 0.0 } else { dev(j, j + c, a) };
        let db = if b == j + c { 0.0 } else { dev(j, j + c, b) };
        let v = (da - db).abs();
        if best.is_none_or(|x| v > x) {
            best = Some(v);
        }
    }
    best
}

/// Mid-chord versine deviation series for a symmetric chord of 2h steps:
/// `dev(i−h, i+h, i)` at each i with both ends on the grid.
pub fn midchord_series(
    n: usize,
    h: usize,
    dev: impl Fn(usize, usize, usize) -> f64,
) -> Vec<Option<f64>> {
    (0..n)
        .map(|i| (i >= h && i + h < n).then(|| dev(i - h, i + h, i)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const D: f64 = 0.625;

    #[test]
    fn sinusoid_midchord_transfer_gain() {
        // y = A sin(2π s/λ): y(s) − (y(s−C/2)+y(s+C/2))/2 = y(s)(1 − cos(πC/λ)).
        for &(lambda, chord_m) in &[(30.0, 10.0), (12.5, 10.0), (80.0, 30.0), (10.0, 10.0)] {
            let a = 1e-3;
            let up: Vec<f64> = (0..400)
                .map(|k| a * (2.0 * PI * k as f64 * D / lambda).sin())
                .collect();
            let h = (chord_m / 2.0 / D) as usize;
            let v = midchord_series(up.len(), h, |i0, i1, i| versine_vertical(&up, i0, i1, i));
            let g = 1.0 - (PI * chord_m / lambda).cos();
            for i in h..up.len() - h {
                assert!(
                    (v[i].unwrap() - g * up[i]).abs() < 1e-15,
                    "λ={lambda} C={chord_m}"
                );
            }
            // same through the horizontal versine on a straight north-bound track
            // with a lateral (east = right) sinusoid
            let ne: Vec<[f64; 2]> = (0..400).map(|k| [k as f64 * D, up[k]]).collect();
            let vh = midchord_series(ne.len(), h, |i0, i1, i| versine_horizontal(&ne, i0, i1, i));
            for i in h..ne.len() - h {
                // exact in the chord frame; the chord tilt changes it at O(slope²)
                assert!((vh[i].unwrap() - g * up[i]).abs() < 1e-9);
            }
        }
    }

    fn circle(r: f64, n: usize, right: bool) -> Vec<[f64; 2]> {
        // arc-length parametrised circle starting north-bound at the origin
        (0..n)
            .map(|k| {
                let th = k as f64 * D / r;
                let e = r * (1.0 - th.cos());
                [r * th.sin(), if right { e } else { -e }]
            })
            .collect()
    }

    #[test]
    fn circle_sagitta_exact_and_first_order() {
        let r = 300.0;
        let ne = circle(r, 200, true);
        let (i0, i1) = (10usize, 10 + 48);
        let chord = ((ne[i1][0] - ne[i0][0]).powi(2) + (ne[i1][1] - ne[i0][1]).powi(2)).sqrt();
        let sag = r - (r * r - chord * chord / 4.0).sqrt();
        let v = versine_horizontal(&ne, i0, i1, i0 + 24);
        // right-hand curve: mid point lies left of the chord → negative
        assert!((v + sag).abs() < 1e-9, "{v} vs {sag}");
        // first order C²/(8R), relative error O(C²/R²) ≈ 1e-3 here
        assert!((sag - 30.0f64.powi(2) / (8.0 * r)).abs() < 2e-3 * sag);
        let ne_l = circle(r, 200, false);
        assert!((versine_horizontal(&ne_l, i0, i1, i0 + 24) - sag).abs() < 1e-9);
        // off-centre point at arc distance a: exact versine is the distance of
        // the point from the chord: R cos(θa − θc/2)... check against first order
        let a = 5.0;
        let va = versine_horizontal(&ne_l, i0, i1, i0 + 8);
        assert!((va - a * (30.0 - a) / (2.0 * r)).abs() < 1e-3 * va);
    }

    #[test]
    fn delta_v_zero_for_design_circle_and_closed_form_on_sinusoid() {
        let r = 800.0;
        let n = 600;
        let design = circle(r, n, true);
        let spec = ChordSpec::from_m(30.0, 5.0, D).unwrap();
        // measured = design exactly → ΔV = 0 everywhere
        let dv = delta_v_series(n, spec, |i0, i1, i| {
            versine_horizontal(&design, i0, i1, i) - versine_horizontal(&design, i0, i1, i)
        });
        assert!(dv.iter().flatten().all(|v| *v == 0.0));
        // mid points j + 4 … j + 44 for j = 0 … n − 49: every point from 4 to n − 5
        assert_eq!(dv.iter().flatten().count(), n - 8);

        // vertical channel: design = vertical circle (sag curve), measured =
        // design + A sin(2π s/λ). ΔV(j, k) = |e(a) − e(b)| with
        // e(x) = y(x) − y(j) − (x − j)/C (y(j+C) − y(j)), y the sinusoid.
        let (amp, lambda) = (1.5e-3, 20.0);
        let s = |k: usize| k as f64 * D;
        let y = |x: f64| amp * (2.0 * PI * x / lambda).sin();
        let des: Vec<f64> = (0..n).map(|k| r - (r * r - s(k).powi(2)).sqrt()).collect();
        let meas: Vec<f64> = (0..n).map(|k| des[k] + y(s(k))).collect();
        let dv = delta_v_series(n, spec, |i0, i1, i| {
            versine_vertical(&meas, i0, i1, i) - versine_vertical(&des, i0, i1, i)
        });
        let e = |j: usize, x: f64| y(x) - y(s(j)) - (x - s(j)) / 30.0 * (y(s(j) + 30.0) - y(s(j)));
        for mid in 100..400 {
            let mut best: f64 = 0.0;
            for k in 0..6 {
                let j = mid as i64 - 8 * k - 4;
                if j < 0 || j as usize + 48 >= n {
                    continue;
                }
                let j = j as usize;
                let a = s(j) + 5.0 * k as f64;
                best = best.max((e(j, a) - e(j, a + 5.0)).abs());
            }
            assert!((dv[mid].unwrap() - best).abs() < 1e-12, "mid {mid}");
        }
        // the single-point form used by the monitor gives the same series
        for mid in 0..n {
            let at = delta_v_at(n, spec, mid, |i0, i1, i| {
                versine_vertical(&meas, i0, i1, i) - versine_vertical(&des, i0, i1, i)
            });
            match (at, dv[mid]) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 1e-15),
                (None, None) => {}
                x => panic!("mid {mid}: {x:?}"),
            }
        }
        // the 1.5 mm, 20 m sinusoid exceeds the 2 mm limit somewhere
        let mx = dv.iter().flatten().cloned().fold(0.0, f64::max);
        assert!(mx > 2e-3 && mx < 4.0 * amp, "{mx}");
    }
}
