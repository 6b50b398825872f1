//! From time to distance: travelled distance, passes (one per direction of
//! travel, stops removed), the track frame, and resampling on a uniform
//! distance grid (default 0.625 m, the sleeper spacing).
//!
//! Track frame (per epoch, from the direction of the horizontal velocity,
//! ψ = atan2(v_E, v_N)):
//! - along   = (cos ψ, sin ψ, 0) in NED: positive in the direction of travel;
//! - lateral = (−sin ψ, cos ψ, 0): horizontal, positive to the RIGHT of the
//!   direction of travel;
//! - vertical = −down: positive UP.
//!
//! On a return pass (trolley pulled back) the along and lateral axes flip with
//! the direction of travel: every pass is analysed on its own.

/// Horizontal heading of a NED velocity (direction of travel), rad.
pub fn travel_heading_rad(vel_ned_mps: &[f64; 3]) -> f64 {
    vel_ned_mps[1].atan2(vel_ned_mps[0])
}

/// NED vector → [along, lateral (right), vertical (up)] for heading ψ.
pub fn ned_to_track(v_ned: &[f64; 3], heading_rad: f64) -> [f64; 3] {
    let (s, c) = heading_rad.sin_cos();
    [
        c * v_ned[0] + s * v_ned[1],
        -s * v_ned[0] + c * v_ned[1],
        -v_ned[2],
    ]
}

/// Speed (3-D norm), m/s.
pub fn speed_mps(vel_ned_mps: &[f64; 3]) -> f64 {
    (vel_ned_mps[0].powi(2) + vel_ned_mps[1].powi(2) + vel_ned_mps[2].powi(2)).sqrt()
}

/// Travelled distance at each epoch: trapezoidal integral of the speed, m
/// (starts at 0). Epochs with non-increasing time add nothing.
pub fn cumulative_distance_m(t_s: &[f64], speed_mps: &[f64]) -> Vec<f64> {
    let mut d = Vec::with_capacity(t_s.len());
    let mut acc = 0.0;
    for i in 0..t_s.len() {
        if i > 0 {
            let dt = t_s[i] - t_s[i - 1];
            if dt > 0.0 {
                acc += 0.5 * (speed_mps[i] + speed_mps[i - 1]) * dt;
            }
        }
        d.push(acc);
    }
    d
}

/// Settings for splitting a run into passes.
#[derive(Debug, Clone, Copy)]
pub struct PassConfig {
    /// Epochs slower than this are stops and are excluded, m/s.
    pub min_speed_mps: f64,
    /// Passes shorter than this are dropped (and counted), m.
    pub min_length_m: f64,
}

impl Default for PassConfig {
    fn default() -> Self {
        Self {
            min_speed_mps: 0.2,
            min_length_m: 20.0,
        }
    }
}

/// One pass: a direction of travel. `epochs` are the indices of its moving
/// epochs in time order (stops inside the pass are left out).
#[derive(Debug, Clone, PartialEq)]
pub struct Pass {
    pub epochs: Vec<usize>,
    /// +1 same direction as the first moving epoch of the run, −1 opposite.
    pub direction: i8,
    pub length_m: f64,
}

/// Result of [`split_passes`], with what was left out.
#[derive(Debug, Clone, Default)]
pub struct PassSplit {
    pub passes: Vec<Pass>,
    pub stopped_epochs: usize,
    pub dropped_short_passes: usize,
    pub dropped_short_epochs: usize,
}

/// Split epochs into passes: moving epochs (speed ≥ min) grouped by direction
/// of travel relative to the first moving epoch (cos(ψ − ψ0) sign). A stop
/// followed by motion in the same direction continues the pass; a reversal
/// starts a new one.
pub fn split_passes(vel_ned_mps: &[[f64; 3]], dist_m: &[f64], cfg: &PassConfig) -> PassSplit {
    let mut out = PassSplit::default();
    let mut psi0: Option<f64> = None;
    let mut cur: Option<Pass> = None;
    let finish = |p: Pass, out: &mut PassSplit| {
        if p.length_m >= cfg.min_length_m && p.epochs.len() >= 2 {
            out.passes.push(p);
        } else {
            out.dropped_short_passes += 1;
            out.dropped_short_epochs += p.epochs.len();
        }
    };
    for (i, v) in vel_ned_mps.iter().enumerate() {
        if speed_mps(v) < cfg.min_speed_mps {
            out.stopped_epochs += 1;
            continue;
        }
        let psi = travel_heading_rad(v);
        let p0 = *psi0.get_or_insert(psi);
        let dir: i8 = if (psi - p0).cos() >= 0.0 { 1 } else { -1 };
        match cur.as_mut() {
            Some(p) if p.direction == dir => {
                p.epochs.push(i);
                p.length_m = dist_m[i] - dist_m[p.epochs[0]];
            }
            _ => {
                if let Some(p) = cur.take() {
                    finish(p, &mut out);
                }
                cur = Some(Pass {
                    epochs: vec![i],
                    direction: dir,
                    length_m: 0.0,
                });
            }
        }
    }
    if let Some(p) = cur.take() {
        finish(p, &mut out);
    }
    out
}

/// Values resampled on a uniform grid.
#[derive(Debug, Clone, Default)]
pub struct Grid<const K: usize> {
    /// Grid abscissae: x0 + k·spacing, m.
    pub x_m: Vec<f64>,
    pub values: Vec<[f64; K]>,
    /// Input points skipped because their abscissa did not increase.
    pub non_increasing: usize,
}

/// Linear interpolation of `values` (at strictly increasing abscissae `x`,
/// non-increasing points are skipped and counted) on the grid
/// ⌈x_first/Δ⌉·Δ, …, ≤ x_last. Grid points are multiples of Δ, so passes
/// resampled on the same chainage share grid points.
pub fn resample_uniform<const K: usize>(x: &[f64], values: &[[f64; K]], spacing_m: f64) -> Grid<K> {
    let mut g = Grid {
        x_m: Vec::new(),
        values: Vec::new(),
        non_increasing: 0,
    };
    if x.is_empty() || spacing_m <= 0.0 {
        return g;
    }
    // Keep strictly increasing points only.
    let mut keep: Vec<usize> = Vec::with_capacity(x.len());
    for i in 0..x.len() {
        match keep.last() {
            Some(&j) if x[i] <= x[j] => g.non_increasing += 1,
            _ => keep.push(i),
        }
    }
    if keep.len() < 2 {
        return g;
    }
    let x_first = x[keep[0]];
    let x_last = x[*keep.last().unwrap()];
    let mut k = (x_first / spacing_m - 1e-9).ceil() as i64;
    let mut j = 0usize;
    loop {
        let xg = k as f64 * spacing_m;
        if xg > x_last + 1e-9 * spacing_m {
            break;
        }
        while j + 2 < keep.len() && x[keep[j + 1]] < xg {
            j += 1;
        }
        let (a, b) = (keep[j], keep[j + 1]);
        let w = ((xg - x[a]) / (x[b] - x[a])).clamp(0.0, 1.0);
        let mut v = [0.0; K];
        for (c, vc) in v.iter_mut().enumerate() {
            *vc = values[a][c] + w * (values[b][c] - values[a][c]);
        }
        g.x_m.push(xg);
        g.values.push(v);
        k += 1;
    }
    g
}

/// Linear interpolation of a time series at time `t`, with a moving cursor
/// (`cursor` is advanced; call with increasing `t` for O(1) per query).
/// `None` outside [t_first, t_last].
pub fn interp_at<const K: usize>(
    t_s: &[f64],
    values: &[[f64; K]],
    t: f64,
    cursor: &mut usize,
) -> Option<[f64; K]> {
    let n = t_s.len();
    if n == 0 || t < t_s[0] || t > t_s[n - 1] {
        return None;
    }
    if n == 1 {
        return Some(values[0]);
    }
    if *cursor >= n - 1 || t_s[*cursor] > t {
        // restart (binary search)
        *cursor = match t_s.binary_search_by(|v| v.partial_cmp(&t).unwrap()) {
            Ok(i) => i.min(n - 2),
            Err(i) => i.saturating_sub(1).min(n - 2),
        };
    }
    while *cursor + 1 < n - 1 && t_s[*cursor + 1] <= t {
        *cursor += 1;
    }
    let (a, b) = (*cursor, *cursor + 1);
    let dt = t_s[b] - t_s[a];
    let w = if dt > 0.0 { (t - t_s[a]) / dt } else { 0.0 };
    let mut v = [0.0; K];
    for (c, vc) in v.iter_mut().enumerate() {
        *vc = values[a][c] + w * (values[b][c] - values[a][c]);
    }
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn track_frame_axes() {
        // Heading east: along = east, lateral (right) = south, vertical = up.
        let h = travel_heading_rad(&[0.0, 3.0, 0.0]);
        let e = ned_to_track(&[1.0, 2.0, 3.0], h);
        assert!((e[0] - 2.0).abs() < 1e-12);
        assert!(
            (e[1] + 1.0).abs() < 1e-12,
            "north is left of east-bound travel"
        );
        assert!((e[2] + 3.0).abs() < 1e-12, "down 3 m is vertical −3 m");
        // Heading north: lateral = east.
        let e = ned_to_track(&[0.0, 1.0, 0.0], 0.0);
        assert!((e[1] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn distance_and_passes_with_stop_and_reversal() {
        // 10 s at 3 m/s north, 2 s stopped, 10 s at 3 m/s north, stop, 10 s south.
        let mut t = vec![];
        let mut v = vec![];
        let mut k = 0.0;
        let mut push = |vn: f64, n: usize, t: &mut Vec<f64>, v: &mut Vec<[f64; 3]>| {
            for _ in 0..n {
                t.push(k);
                v.push([vn, 0.0, 0.0]);
                k += 0.1;
            }
        };
        push(3.0, 100, &mut t, &mut v);
        push(0.0, 20, &mut t, &mut v);
        push(3.0, 100, &mut t, &mut v);
        push(0.0, 20, &mut t, &mut v);
        push(-3.0, 100, &mut t, &mut v);
        let sp: Vec<f64> = v.iter().map(speed_mps).collect();
        let d = cumulative_distance_m(&t, &sp);
        // 3 ramps of half a step (0.15 m each side) at each transition.
        assert!((d[d.len() - 1] - (3.0 * 9.9 * 3.0 + 4.0 * 0.15)).abs() < 1e-9);
        let s = split_passes(&v, &d, &PassConfig::default());
        assert_eq!(s.passes.len(), 2);
        assert_eq!(s.passes[0].direction, 1);
        assert_eq!(s.passes[0].epochs.len(), 200);
        assert_eq!(s.passes[1].direction, -1);
        assert_eq!(s.stopped_epochs, 40);
    }

    #[test]
    fn resample_linear_exact() {
        let x = [0.1, 0.7, 0.7, 2.0, 3.3];
        let vals: Vec<[f64; 1]> = x.iter().map(|x| [2.0 * x + 1.0]).collect();
        let g = resample_uniform(&x, &vals, 0.625);
        assert_eq!(g.non_increasing, 1);
        assert_eq!(g.x_m.len(), 5); // 0.625, 1.25, 1.875, 2.5, 3.125
        for (xg, v) in g.x_m.iter().zip(&g.values) {
            assert!((v[0] - (2.0 * xg + 1.0)).abs() < 1e-12);
        }
        let mut c = 0;
        let t = [0.0, 1.0, 2.0];
        let y = [[0.0], [10.0], [30.0]];
        assert_eq!(interp_at(&t, &y, 1.5, &mut c), Some([20.0]));
        assert_eq!(interp_at(&t, &y, 0.5, &mut c), Some([5.0]));
        assert_eq!(interp_at(&t, &y, 2.5, &mut c), None);
    }
}
