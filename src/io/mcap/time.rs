//! GPS time to Unix time: the one table of leap seconds.
//!
//! railnav's `Header.t_s` is continuous GPS seconds (`week · 604800 + seconds
//! of week`, counted from the GPS epoch 1980-01-06 00:00:00 UTC). GPS time has
//! no leap seconds; UTC (and so Unix time) has. Unix seconds of a GPS instant
//! are `t_gps + 315 964 800 − (GPS − UTC)`, where GPS − UTC is the number of
//! leap seconds inserted since 1980 (18 s since 2017-01-01).
//!
//! [`LEAP_SECONDS`] must gain a row when the IERS announces a new leap second
//! (Bulletin C); no leap second is scheduled as of this table.

/// Unix time of the GPS epoch, 1980-01-06 00:00:00 UTC, s.
pub const GPS_EPOCH_UNIX_S: i64 = 315_964_800;

/// (Unix time of the UTC midnight from which it holds, GPS − UTC in s), in
/// date order. Before the first row GPS − UTC is 0.
pub const LEAP_SECONDS: &[(i64, i64)] = &[
    (362_793_600, 1),    // 1981-07-01
    (394_329_600, 2),    // 1982-07-01
    (425_865_600, 3),    // 1983-07-01
    (489_024_000, 4),    // 1985-07-01
    (567_993_600, 5),    // 1988-01-01
    (631_152_000, 6),    // 1990-01-01
    (662_688_000, 7),    // 1991-01-01
    (709_948_800, 8),    // 1992-07-01
    (741_484_800, 9),    // 1993-07-01
    (773_020_800, 10),   // 1994-07-01
    (820_454_400, 11),   // 1996-01-01
    (867_715_200, 12),   // 1997-07-01
    (915_148_800, 13),   // 1999-01-01
    (1_136_073_600, 14), // 2006-01-01
    (1_230_768_000, 15), // 2009-01-01
    (1_341_100_800, 16), // 2012-07-01
    (1_435_708_800, 17), // 2015-07-01
    (1_483_228_800, 18), // 2017-01-01
];

/// GPS − UTC in whole seconds at GPS time `gps_s` (seconds since the GPS
/// epoch). A row takes effect at the GPS second that is its UTC midnight.
pub fn gps_minus_utc_s(gps_s: i64) -> i64 {
    LEAP_SECONDS
        .iter()
        .rev()
        .find(|&&(unix, off)| gps_s >= unix - GPS_EPOCH_UNIX_S + off)
        .map_or(0, |&(_, off)| off)
}

/// Unix nanoseconds (UTC) of GPS time `t_s` (f64 seconds since the GPS epoch),
/// with the GPS − UTC offset used. `None` for NaN or a time outside
/// `[0, u64::MAX]` ns of Unix time. The whole seconds and the fraction are
/// converted separately, so the result is exact to f64's resolution of `t_s`.
pub fn gps_to_unix_ns(t_s: f64) -> Option<(u64, i64)> {
    if !t_s.is_finite() || t_s.abs() > 1e10 {
        return None;
    }
    let whole = t_s.floor();
    let frac_ns = ((t_s - whole) * 1e9).round() as i128;
    let off = gps_minus_utc_s(whole as i64);
    let unix_s = whole as i128 + GPS_EPOCH_UNIX_S as i128 - off as i128;
    let ns = unix_s * 1_000_000_000 + frac_ns;
    u64::try_from(ns).ok().map(|ns| (ns, off))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leap_second_table_matches_known_dates() {
        // 2017-01-01 00:00:00 UTC is GPS second 1 167 264 018 (offset 18).
        assert_eq!(gps_minus_utc_s(1_167_264_018), 18);
        assert_eq!(gps_minus_utc_s(1_167_264_017), 17);
        assert_eq!(
            gps_to_unix_ns(1_167_264_018.0),
            Some((1_483_228_800_000_000_000, 18))
        );
        // 2006-01-01 00:00:00 UTC = GPS 820 108 814; the leap second
        // 2005-12-31 23:59:60 is GPS 820 108 813, still offset 13.
        assert_eq!(gps_minus_utc_s(820_108_814), 14);
        assert_eq!(gps_minus_utc_s(820_108_813), 13);
        // The GPS epoch and the first leap second (1981-07-01).
        assert_eq!(gps_to_unix_ns(0.0), Some((315_964_800_000_000_000, 0)));
        assert_eq!(gps_minus_utc_s(362_793_600 - GPS_EPOCH_UNIX_S), 0);
        assert_eq!(gps_minus_utc_s(362_793_600 - GPS_EPOCH_UNIX_S + 1), 1);
        // The sample survey: GPS week 2345, 356 400 s of week =
        // 2024-12-19 02:59:42 UTC (Thursday 03:00 GPS).
        let (ns, off) = gps_to_unix_ns(2345.0 * 604_800.0 + 356_400.0).unwrap();
        assert_eq!((ns, off), (1_734_577_182_000_000_000, 18));
        // Rows are in date order with the offset rising by one each.
        for w in LEAP_SECONDS.windows(2) {
            assert!(w[0].0 < w[1].0 && w[1].1 == w[0].1 + 1);
        }
    }

    #[test]
    fn fractions_are_exact_and_bad_times_are_none() {
        let t = 2345.0 * 604_800.0 + 356_400.005;
        let (ns, _) = gps_to_unix_ns(t).unwrap();
        // f64 resolves 1.4e9 s to ~0.24 us.
        assert!(
            (ns as i128 - 1_734_577_182_005_000_000i128).abs() < 300,
            "{ns}"
        );
        assert_eq!(gps_to_unix_ns(1.5).unwrap().0, 315_964_801_500_000_000);
        assert_eq!(gps_to_unix_ns(f64::NAN), None);
        assert_eq!(gps_to_unix_ns(f64::INFINITY), None);
        assert_eq!(gps_to_unix_ns(1e30), None);
        assert_eq!(gps_to_unix_ns(-4e8), None); // before 1970
    }
}
