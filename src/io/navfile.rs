//! The one reader of KF-GINS `.nav` files as a trajectory (11 columns: GPS
//! week, seconds of week, lat, lon (deg), h (m), vN, vE, vD (m/s), roll,
//! pitch, yaw (deg)), used by `railnav process`, `railnav report` and the
//! monitor stage. Parsing and unit conversion are [`crate::io::kfgins::NavReader`]'s.

use crate::metrics::accuracy::Trajectory;
use anyhow::bail;
use std::path::Path;

/// A `.nav` file as a [`Trajectory`]. Time base: seconds of week, as the
/// pipeline streams (KF-GINS writes week 0 in its own outputs, so the week is
/// not kept). Times must increase: the first that does not is named by file
/// and line, as is a malformed line.
pub fn read_trajectory(path: &Path) -> anyhow::Result<Trajectory> {
    let mut rd = crate::io::kfgins::NavReader::open(path)?;
    let mut tr = Trajectory::default();
    while let Some(rec) = rd.next() {
        let r = rec?;
        if let Some(&prev) = tr.t_s.last() {
            if r.t_s <= prev {
                bail!(
                    "{}:{}: time {} s does not increase (previous {prev} s)",
                    path.display(),
                    rd.line_no(),
                    r.t_s
                );
            }
        }
        tr.t_s.push(r.t_s);
        tr.blh.push([r.lat_rad, r.lon_rad, r.h_m]);
        tr.vel_ned_mps.push(r.vel_ned_mps);
        tr.rpy_rad.push(r.att_rpy_rad);
    }
    Ok(tr)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROW: &str = "2300 100.0 30.5 114.25 20.0 1 2 3 0 0 90\n";

    #[test]
    fn reads_rows_in_si_units() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.nav");
        std::fs::write(&p, format!("{ROW}{}", ROW.replace("100.0", "100.005"))).unwrap();
        let t = read_trajectory(&p).unwrap();
        assert_eq!(t.len(), 2);
        assert!((t.t_s[1] - 100.005).abs() < 1e-12);
        assert!((t.rpy_rad[0][2] - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    }

    #[test]
    fn a_time_that_does_not_increase_is_named_by_line() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.nav");
        std::fs::write(&p, format!("{ROW}{ROW}")).unwrap();
        let e = read_trajectory(&p).unwrap_err().to_string();
        assert!(
            e.contains("a.nav:2") && e.contains("does not increase"),
            "{e}"
        );
    }
}
