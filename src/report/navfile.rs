//! The report's inputs: `.nav` trajectories (through the one `.nav` reader,
//! [`crate::io::navfile`]) and the `track.csv` sleeper points.

use crate::metrics::accuracy::Trajectory;
use anyhow::{bail, Context};
use std::path::Path;

/// A KF-GINS `.nav` file as a [`Trajectory`] of at least 2 epochs, read by
/// the one `.nav` reader ([`crate::io::navfile::read_trajectory`]: units
/// converted, malformed lines and times that do not increase named by file
/// and line).
pub fn read_nav(path: &Path) -> anyhow::Result<Trajectory> {
    let tr = crate::io::navfile::read_trajectory(path)?;
    if tr.len() < 2 {
        bail!("{}: fewer than 2 epochs", path.display());
    }
    Ok(tr)
}

/// Rail-contact-point truth / survey points at sleepers (track.csv):
/// header with `chainage_m`, `lat_deg`, `lon_deg`, `h_m` (other columns ignored).
#[derive(Debug, Clone)]
pub struct TrackPoints {
    pub chainage_m: Vec<f64>,
    pub blh: Vec<[f64; 3]>,
}

pub fn read_track_csv(path: &Path) -> anyhow::Result<TrackPoints> {
    use crate::geometry::design::{find_col, read_csv};
    let (h, rows, lines) = read_csv(path)?;
    let hs: Vec<&str> = h.iter().map(String::as_str).collect();
    let need = |names: &[&str]| {
        find_col(&hs, names).with_context(|| {
            format!(
                "{}:1: expected a column {} in the header (found {})",
                path.display(),
                names[0],
                h.join(",")
            )
        })
    };
    let (c, la, lo, hh) = (
        need(&["chainage_m", "chainage", "s_m"])?,
        need(&["lat_deg", "lat"])?,
        need(&["lon_deg", "lon"])?,
        need(&["h_m", "height_m", "h"])?,
    );
    let mut tp = TrackPoints {
        chainage_m: vec![],
        blh: vec![],
    };
    for (r, ln) in rows.iter().zip(&lines) {
        if let Some(&p) = tp.chainage_m.last() {
            if r[c] <= p {
                bail!(
                    "{}:{}: chainage_m must increase ({} after {p})",
                    path.display(),
                    ln,
                    r[c]
                );
            }
        }
        tp.chainage_m.push(r[c]);
        tp.blh.push([r[la].to_radians(), r[lo].to_radians(), r[hh]]);
    }
    if tp.chainage_m.len() < 2 {
        bail!("{}: fewer than 2 track points", path.display());
    }
    Ok(tp)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_and_reports_errors_with_line() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.nav");
        std::fs::write(&p, "2300 100.0 30.5 114.25 20.0 1 2 3 0 0 90\n2300 100.005 30.5 114.25 20.0 1 2 3 0 0 90\n").unwrap();
        let t = read_nav(&p).unwrap();
        assert_eq!(t.len(), 2);
        assert!((t.t_s[0] - 100.0).abs() < 1e-12);
        assert!((t.rpy_rad[0][2] - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        std::fs::write(
            &p,
            "2300 100.0 30.5 114.25 20.0 1 2 3 0 0 90\n2300 100.0 30.5 x 20 1 2 3 0 0 90\n",
        )
        .unwrap();
        let e = read_nav(&p).unwrap_err().to_string();
        assert!(e.contains("a.nav:2") && e.contains("column 4"), "{e}");
        std::fs::write(
            &p,
            "2300 100.0 30.5 114.25 20.0 1 2 3 0 0 90\n2300 100.0 30.5\n",
        )
        .unwrap();
        let e = read_nav(&p).unwrap_err().to_string();
        assert!(e.contains("a.nav:2") && e.contains("11 columns"), "{e}");
    }
}

/// Position std of a KF-GINS 22-column std file (`railnav_std.txt`): time
/// (s of week, as the .nav) and the N, E, D position std, m (columns 2–4).
#[derive(Debug, Clone, Default)]
pub struct PositionStd {
    pub t_s: Vec<f64>,
    pub ned_m: Vec<[f64; 3]>,
}

pub fn read_std(path: &Path) -> anyhow::Result<PositionStd> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
    let mut out = PositionStd::default();
    for (k, line) in text.lines().enumerate() {
        if line.trim().is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| {
                anyhow::anyhow!(
                    "{}:{}: expected 22 numbers (t, 21 std), found {:?}",
                    path.display(),
                    k + 1,
                    line.chars().take(80).collect::<String>()
                )
            })?;
        if f.len() != 22 || f.iter().any(|v| !v.is_finite()) {
            bail!(
                "{}:{}: expected 22 finite numbers (t, 21 std), found {}",
                path.display(),
                k + 1,
                f.len()
            );
        }
        if out.t_s.last().is_some_and(|t| f[0] <= *t) {
            bail!("{}:{}: time does not increase", path.display(), k + 1);
        }
        out.t_s.push(f[0]);
        out.ned_m.push([f[1], f[2], f[3]]);
    }
    if out.t_s.len() < 2 {
        bail!("{}: fewer than 2 rows", path.display());
    }
    Ok(out)
}
