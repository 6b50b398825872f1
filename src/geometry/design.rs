//! Design geometry on the chainage grid: from a design CSV, or a fitted
//! smooth design line (local cubic least squares).
//!
//! Design CSV (comma separated, one header line, `#` comments allowed),
//! column names matched case-insensitively:
//! - `chainage_m` (required, increasing);
//! - coordinate mode: `lat_deg`, `lon_deg`, `h_m` of the design centre line
//!   (rail contact point line), or
//! - versine mode: `curv_h_1pm` and `curv_v_1pm`: design curvature (horizontal
//!   dψ/ds, positive turning right; vertical d(grade)/ds, positive sag), or
//!   `v10_h_m` and `v10_v_m`: design 10 m mid-chord versines (converted to
//!   curvature κ = −8 v / C²). In versine mode the design versine of a point
//!   at a from the chord start on a chord C is −κ(s)·a·(C − a)/2 with κ at the
//!   point: exact for constant curvature, first order elsewhere.

use anyhow::{bail, Context};
use std::path::Path;

/// Fitted design line: local cubic least squares over ±`half_window` steps,
/// evaluated at the centre (the window is clipped at the ends of the data).
/// Preserves any cubic exactly (straights, circles and clothoids to first
/// order); a sinusoid of wavelength λ ≪ window is removed.
pub fn fit_local_cubic(y: &[f64], half_window: usize) -> Vec<f64> {
    use nalgebra::{Matrix4, Vector4};
    let n = y.len();
    let mut out = Vec::with_capacity(n);
    let h = half_window.max(2) as f64;
    for i in 0..n {
        let lo = i.saturating_sub(half_window);
        let hi = (i + half_window).min(n.saturating_sub(1));
        let mut a = Matrix4::<f64>::zeros();
        let mut b = Vector4::<f64>::zeros();
        for (k, yk) in y.iter().enumerate().take(hi + 1).skip(lo) {
            let x = (k as f64 - i as f64) / h;
            let p = Vector4::new(1.0, x, x * x, x * x * x);
            a += p * p.transpose();
            b += p * *yk;
        }
        let v = match a.try_inverse() {
            Some(ai) if hi - lo >= 4 => (ai * b)[0],
            _ => y[i],
        };
        out.push(v);
    }
    out
}

/// A design read from CSV.
#[derive(Debug, Clone)]
pub enum DesignFile {
    /// Chainage and design positions (lat, lon rad, h m).
    Coordinates {
        chainage_m: Vec<f64>,
        blh: Vec<[f64; 3]>,
    },
    /// Chainage and design curvature [horizontal, vertical], 1/m.
    Curvature {
        chainage_m: Vec<f64>,
        curv_1pm: Vec<[f64; 2]>,
    },
}

fn split_fields(line: &str) -> Vec<&str> {
    line.split([',', ';', '\t'])
        .map(|s| s.trim())
        .filter(|s| !s.is_empty())
        .collect()
}

/// Column indices of a header by accepted names (case-insensitive).
pub fn find_col(header: &[&str], names: &[&str]) -> Option<usize> {
    header
        .iter()
        .position(|h| names.iter().any(|n| h.eq_ignore_ascii_case(n)))
}

/// Read a CSV of numbers with a header line; returns (header, rows, line numbers).
/// A parsed CSV: header names, numeric rows, and the 1-based line number of each row.
pub type Csv = (Vec<String>, Vec<Vec<f64>>, Vec<usize>);

pub fn read_csv(path: &Path) -> anyhow::Result<Csv> {
    let txt =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut header: Option<Vec<String>> = None;
    let mut rows = Vec::new();
    let mut lines = Vec::new();
    for (ln, line) in txt.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f = split_fields(line);
        match &header {
            None => header = Some(f.iter().map(|s| s.to_string()).collect()),
            Some(h) => {
                if f.len() < h.len() {
                    bail!(
                        "{}:{}: expected {} comma-separated numbers ({}), found {}",
                        path.display(),
                        ln + 1,
                        h.len(),
                        h.join(","),
                        f.len()
                    );
                }
                let mut r = Vec::with_capacity(f.len());
                for (c, s) in f.iter().enumerate() {
                    r.push(s.parse::<f64>().map_err(|_| {
                        anyhow::anyhow!(
                            "{}:{}: column {} ({}): expected a number, found {s:?}",
                            path.display(),
                            ln + 1,
                            c + 1,
                            h.get(c).map(String::as_str).unwrap_or("?")
                        )
                    })?);
                }
                rows.push(r);
                lines.push(ln + 1);
            }
        }
    }
    let header = header
        .with_context(|| format!("{}: empty file, expected a header line", path.display()))?;
    Ok((header, rows, lines))
}

impl DesignFile {
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let (h, rows, lines) = read_csv(path)?;
        let hs: Vec<&str> = h.iter().map(String::as_str).collect();
        let ch = find_col(&hs, &["chainage_m", "chainage", "s_m"]).with_context(|| {
            format!(
                "{}:1: expected a column chainage_m in the header",
                path.display()
            )
        })?;
        let chainage_m: Vec<f64> = rows.iter().map(|r| r[ch]).collect();
        for k in 1..chainage_m.len() {
            if chainage_m[k] <= chainage_m[k - 1] {
                bail!(
                    "{}:{}: chainage_m must increase ({} after {})",
                    path.display(),
                    lines[k],
                    chainage_m[k],
                    chainage_m[k - 1]
                );
            }
        }
        let col = |names: &[&str]| find_col(&hs, names);
        if let (Some(la), Some(lo), Some(hh)) = (
            col(&["lat_deg", "lat"]),
            col(&["lon_deg", "lon"]),
            col(&["h_m", "height_m", "h"]),
        ) {
            let blh = rows
                .iter()
                .map(|r| [r[la].to_radians(), r[lo].to_radians(), r[hh]])
                .collect();
            return Ok(Self::Coordinates { chainage_m, blh });
        }
        if let (Some(a), Some(b)) = (col(&["curv_h_1pm"]), col(&["curv_v_1pm"])) {
            let curv_1pm = rows.iter().map(|r| [r[a], r[b]]).collect();
            return Ok(Self::Curvature {
                chainage_m,
                curv_1pm,
            });
        }
        if let (Some(a), Some(b)) = (col(&["v10_h_m"]), col(&["v10_v_m"])) {
            let k = -8.0 / 100.0;
            let curv_1pm = rows.iter().map(|r| [k * r[a], k * r[b]]).collect();
            return Ok(Self::Curvature {
                chainage_m,
                curv_1pm,
            });
        }
        bail!(
            "{}:1: expected design columns lat_deg,lon_deg,h_m or curv_h_1pm,curv_v_1pm or v10_h_m,v10_v_m; found {}",
            path.display(),
            h.join(",")
        )
    }
}

/// Linear interpolation in a sorted abscissa; `None` outside.
pub fn interp_sorted<const K: usize>(x: &[f64], v: &[[f64; K]], xq: f64) -> Option<[f64; K]> {
    if x.is_empty() || xq < x[0] || xq > x[x.len() - 1] {
        return None;
    }
    let i = x.partition_point(|&a| a <= xq).clamp(1, x.len() - 1);
    let (a, b) = (i - 1, i);
    let w = if x[b] > x[a] {
        (xq - x[a]) / (x[b] - x[a])
    } else {
        0.0
    };
    let mut o = [0.0; K];
    for c in 0..K {
        o[c] = v[a][c] + w * (v[b][c] - v[a][c]);
    }
    Some(o)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn local_cubic_preserves_cubics_and_removes_short_waves() {
        let y: Vec<f64> = (0..1000)
            .map(|k| {
                let s = k as f64 * 0.625;
                1.0 + 0.01 * s - 2e-5 * s * s + 3e-9 * s * s * s
            })
            .collect();
        let f = fit_local_cubic(&y, 240);
        for (a, b) in y.iter().zip(&f) {
            assert!((a - b).abs() < 1e-9);
        }
        let w: Vec<f64> = (0..2000)
            .map(|k| 1e-3 * (2.0 * PI * k as f64 * 0.625 / 20.0).sin())
            .collect();
        let f = fit_local_cubic(&w, 240);
        let mx = f[300..1700].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(mx < 2e-5, "a 20 m wave leaks {mx}");
    }

    #[test]
    fn design_csv_errors_name_file_and_line() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("design.csv");
        std::fs::write(
            &p,
            "chainage_m,lat_deg,lon_deg,h_m\n0,30,114,20\n1,30,x,20\n",
        )
        .unwrap();
        let e = DesignFile::read(&p).unwrap_err().to_string();
        assert!(e.contains("design.csv:3") && e.contains("lon_deg"), "{e}");
        std::fs::write(&p, "chainage_m,foo\n0,1\n").unwrap();
        let e = DesignFile::read(&p).unwrap_err().to_string();
        assert!(e.contains("expected design columns"), "{e}");
        std::fs::write(&p, "chainage_m,v10_h_m,v10_v_m\n0,0.001,0\n10,0.001,0\n").unwrap();
        match DesignFile::read(&p).unwrap() {
            DesignFile::Curvature { curv_1pm, .. } => {
                assert!((curv_1pm[0][0] + 8e-5).abs() < 1e-15)
            }
            _ => panic!(),
        }
    }
}
