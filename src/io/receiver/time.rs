//! GPS week / seconds of week, and UTC calendar time → GPS time.

use crate::io::mcap::time::{gps_minus_utc_s, GPS_EPOCH_UNIX_S, LEAP_SECONDS};

pub use crate::msg::GPS_WEEK_S as WEEK_S;

/// GPS time as receivers send it: full week number and seconds of week.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpsTime {
    pub week: u16,
    pub tow_s: f64,
}

impl GpsTime {
    /// Continuous GPS seconds since the GPS epoch (railnav's `t_s`).
    pub fn continuous_s(&self) -> f64 {
        self.week as f64 * WEEK_S + self.tow_s
    }

    /// The week and seconds of week of continuous GPS seconds `t_s`
    /// (`None` when negative, not finite or past week 65535).
    pub fn from_continuous_s(t_s: f64) -> Option<GpsTime> {
        if !t_s.is_finite() || t_s < 0.0 {
            return None;
        }
        let week = (t_s / WEEK_S).floor();
        if week > u16::MAX as f64 {
            return None;
        }
        Some(GpsTime {
            week: week as u16,
            tow_s: t_s - week * WEEK_S,
        })
    }
}

/// Days since 1970-01-01 of a proleptic Gregorian date (Howard Hinnant's
/// `days_from_civil`).
pub fn days_from_civil(year: i64, month: u32, day: u32) -> i64 {
    let y = if month <= 2 { year - 1 } else { year };
    let era = if y >= 0 { y } else { y - 399 } / 400;
    let yoe = y - era * 400;
    let m = month as i64;
    let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + day as i64 - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The date of days since 1970-01-01 (inverse of [`days_from_civil`]).
pub fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = if z >= 0 { z } else { z - 146_096 } / 146_097;
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (
        if m <= 2 {
            yoe + era * 400 + 1
        } else {
            yoe + era * 400
        },
        m,
        d,
    )
}

/// GPS time of a UTC date and time of day (seconds, with fraction), and the
/// GPS − UTC offset used. `None` before the GPS epoch.
pub fn gps_from_utc(year: i64, month: u32, day: u32, sod_s: f64) -> Option<(GpsTime, i32)> {
    let unix_day_s = days_from_civil(year, month, day) * 86_400;
    let whole = sod_s.floor();
    let unix_s = unix_day_s + whole as i64;
    // The table is keyed on the Unix (UTC) midnight each offset holds from.
    let leap = LEAP_SECONDS
        .iter()
        .rev()
        .find(|&&(from, _)| unix_s >= from)
        .map_or(0, |&(_, off)| off);
    let t = (unix_s - GPS_EPOCH_UNIX_S + leap) as f64 + (sod_s - whole);
    GpsTime::from_continuous_s(t).map(|g| (g, leap as i32))
}

/// UTC date and time of day of a GPS time: (year, month, day, seconds of
/// day) and the GPS − UTC offset used.
pub fn utc_from_gps(t: GpsTime) -> ((i64, u32, u32, f64), i32) {
    let c = t.continuous_s();
    let whole = c.floor();
    let leap = gps_minus_utc_s(whole as i64);
    let unix = whole as i64 + GPS_EPOCH_UNIX_S - leap;
    let day = unix.div_euclid(86_400);
    let sod = unix.rem_euclid(86_400) as f64 + (c - whole);
    let (y, m, d) = civil_from_days(day);
    ((y, m, d, sod), leap as i32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_to_gps_matches_known_dates() {
        // GPS epoch.
        let (g, leap) = gps_from_utc(1980, 1, 6, 0.0).unwrap();
        assert_eq!((g.week, g.tow_s, leap), (0, 0.0, 0));
        // 2017-01-01 00:00:00 UTC = GPS second 1 167 264 018 (18 leap s):
        // week 1930, 18 s into the week (the week began 2016-12-31 23:59:42 UTC).
        let (g, leap) = gps_from_utc(2017, 1, 1, 0.0).unwrap();
        assert_eq!(leap, 18);
        assert_eq!(g.continuous_s(), 1_167_264_018.0);
        assert_eq!((g.week, g.tow_s), (1930, 18.0));
        // One second before: still 17.
        let (g, leap) = gps_from_utc(2016, 12, 31, 86_399.0).unwrap();
        assert_eq!((leap, g.continuous_s()), (17, 1_167_264_016.0));
        // 2024-12-19 12:00:00.25 UTC: GPS week 2345, Thursday.
        let (g, _) = gps_from_utc(2024, 12, 19, 43_200.25).unwrap();
        assert_eq!(g.week, 2345);
        assert_eq!(g.tow_s, 4.0 * 86_400.0 + 43_200.25 + 18.0);
    }

    #[test]
    fn gps_to_utc_inverts_utc_to_gps() {
        for &(y, m, d, s) in &[
            (2024, 12, 19, 43_200.25),
            (2006, 1, 1, 0.5),
            (1999, 3, 1, 86_399.0),
        ] {
            let (g, _) = gps_from_utc(y, m, d, s).unwrap();
            let ((y2, m2, d2, s2), _) = utc_from_gps(g);
            assert_eq!((y2, m2, d2), (y, m, d));
            assert!((s2 - s).abs() < 1e-6, "{s2} {s}");
        }
        assert_eq!(civil_from_days(days_from_civil(2000, 2, 29)), (2000, 2, 29));
    }
}
