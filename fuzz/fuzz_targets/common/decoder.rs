//! The one property every receiver-decoder target checks: arbitrary bytes,
//! pushed whole and in two pieces, give no panic, every byte accounted for
//! (`bytes = frame_bytes + skipped_bytes`), only plausible records, and the
//! same records and counts for any split.
use railnav::io::receiver::{plausible, Format};

pub fn check(format: Format, data: &[u8]) {
    let run = |cut: usize| {
        let mut d = format.decoder();
        let mut out = Vec::new();
        d.push(&data[..cut], &mut |r, _| out.push(*r));
        d.push(&data[cut..], &mut |r, _| out.push(*r));
        d.finish(&mut |r, _| out.push(*r));
        (out, *d.counts())
    };
    let (whole, c) = run(data.len());
    assert_eq!(c.bytes, c.frame_bytes + c.skipped_bytes);
    assert!(whole.iter().all(plausible));
    let cut = data.first().map_or(0, |&b| b as usize % (data.len() + 1));
    assert_eq!(run(cut), (whole, c));
}
