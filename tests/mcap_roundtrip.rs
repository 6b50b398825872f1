//! MCAP audit recordings: every message kind round-trips bit-exactly, and
//! corrupted or truncated files give an error naming the file and record,
//! never a panic.

use std::collections::BTreeMap;
use std::path::Path;

use railnav::io::mcap::{dump, info, DumpFormat, McapCompression, McapReader, McapRecorder};
use railnav::io::raw::{self, MsgSlots};
use railnav::msg::*;

/// Deterministic pseudo-random bytes (xorshift64*).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
}

/// A message with every byte random (NaN payloads, denormals, anything),
/// except a valid header layout/kind and an increasing seq / t.
fn random_msg<T: Message>(rng: &mut Rng, seq: u64) -> T {
    let mut x = T::default();
    let n = core::mem::size_of::<T>();
    // SAFETY: test only; T is plain data, any bit pattern is valid.
    let b = unsafe { core::slice::from_raw_parts_mut((&mut x as *mut T).cast::<u8>(), n) };
    for c in b.chunks_mut(8) {
        let r = rng.next().to_le_bytes();
        c.copy_from_slice(&r[..c.len()]);
    }
    let h = x.header_mut();
    h.layout = LAYOUT_VERSION;
    h.kind = T::KIND as u16;
    h.seq = seq;
    h.t_s = 1.4e9 + seq as f64 * 0.005;
    x
}

/// For each kind, `per_kind` random messages as raw bytes.
fn all_kinds(per_kind: u64) -> Vec<(String, MsgKind, Vec<Vec<u8>>)> {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut out = Vec::new();
    let mut gen = |name: &str, kind: MsgKind| {
        let msgs: Vec<Vec<u8>> = (0..per_kind)
            .map(|s| {
                railnav::with_msg_type!(kind, T => {
                    let m: T = random_msg(&mut rng, s);
                    m.bytes().to_vec()
                })
            })
            .collect();
        out.push((name.to_string(), kind, msgs));
    };
    // Every kind of the message list, on a channel named after its kind.
    for kind in MsgKind::ALL {
        gen(kind.name(), kind);
    }
    // A second channel of an already-used kind.
    gen("nav.filter", MsgKind::Nav);
    out
}

fn write_file(path: &Path, data: &[(String, MsgKind, Vec<Vec<u8>>)], c: McapCompression) {
    let mut rec = McapRecorder::create(path, c).unwrap();
    let chans: Vec<_> = data
        .iter()
        .map(|(n, k, _)| rec.add_channel(n, *k).unwrap())
        .collect();
    let mut slots = MsgSlots::default();
    let n = data[0].2.len();
    // Interleave channels like a live recording.
    for i in 0..n {
        for (j, (_, k, msgs)) in data.iter().enumerate() {
            let m = slots.decode(*k, &msgs[i]).unwrap();
            rec.write(chans[j], m).unwrap();
        }
    }
    let s = rec.finish().unwrap();
    assert_eq!(s.messages, (n * data.len()) as u64);
    assert_eq!(s.clamped_log_times, 0);
}

#[test]
fn every_kind_round_trips_bit_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let data = all_kinds(50);
    assert_eq!(
        data.iter()
            .map(|d| d.1 as u16)
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        MsgKind::ALL.len()
    );
    for c in [
        McapCompression::Zstd,
        McapCompression::Lz4,
        McapCompression::None,
    ] {
        let path = dir.path().join(format!("all-{c:?}.mcap"));
        write_file(&path, &data, c);
        let mut r = McapReader::open(&path).unwrap();
        let mut got: BTreeMap<String, (MsgKind, Vec<Vec<u8>>)> = BTreeMap::new();
        let mut slots = MsgSlots::default();
        while let Some(rec) = r.next_record().unwrap() {
            // Typed reinterpretation gives back the same bytes.
            let m = slots.decode(rec.channel.kind, rec.data).unwrap();
            assert_eq!(m.bytes(), rec.data);
            let h = raw::peek_header(rec.data).unwrap();
            assert_eq!(rec.sequence, h.seq as u32);
            assert_eq!(rec.log_time_ns, railnav::io::mcap::log_time_ns(h.t_s).0);
            got.entry(rec.channel.name.clone())
                .or_insert((rec.channel.kind, vec![]))
                .1
                .push(rec.data.to_vec());
        }
        assert_eq!(got.len(), data.len());
        for (name, kind, msgs) in &data {
            let (k, g) = &got[name];
            assert_eq!(k, kind, "{name}");
            assert!(g == msgs, "{name}: bytes differ after round trip ({c:?})");
        }
        let i = info(&path).unwrap();
        assert_eq!(i.messages, 50 * data.len() as u64);
        assert!(i
            .channels
            .iter()
            .all(|c| c.messages == 50 && c.seq_gaps == 0));
    }
}

#[test]
fn typed_decode_equals_original_struct() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("typed.mcap");
    let mut rng = Rng(7);
    let imu: ImuSample = random_msg(&mut rng, 3);
    let fe: FilterEpoch = random_msg(&mut rng, 4);
    let mut rec = McapRecorder::create(&path, McapCompression::Zstd).unwrap();
    let a = rec.add_channel("imu", MsgKind::Imu).unwrap();
    let b = rec
        .add_channel("filter.epoch", MsgKind::FilterEpoch)
        .unwrap();
    rec.write(a, imu.as_msg_ref()).unwrap();
    rec.write(b, fe.as_msg_ref()).unwrap();
    // Wrong kind on a channel is refused.
    assert!(rec.write(a, fe.as_msg_ref()).is_err());
    rec.finish().unwrap();
    let mut r = McapReader::open(&path).unwrap();
    let x = r.next_record().unwrap().unwrap();
    let back: ImuSample = raw::decode(x.data).unwrap();
    assert_eq!(back.bytes(), imu.bytes());
    let y = r.next_record().unwrap().unwrap();
    assert!(raw::decode::<ImuSample>(y.data).is_err());
    let back: FilterEpoch = raw::decode(y.data).unwrap();
    assert_eq!(back.bytes(), fe.bytes());
    assert!(r.next_record().unwrap().is_none());
}

fn read_all(path: &Path) -> anyhow::Result<u64> {
    let mut r = McapReader::open(path)?;
    let mut n = 0;
    while r.next_record()?.is_some() {
        n += 1;
    }
    Ok(n)
}

#[test]
fn truncated_files_error_at_many_lengths_without_panic() {
    let dir = tempfile::tempdir().unwrap();
    let data: Vec<_> = all_kinds(3).into_iter().take(3).collect();
    for c in [McapCompression::Zstd, McapCompression::None] {
        let path = dir.path().join("full.mcap");
        write_file(&path, &data, c);
        let full = std::fs::read(&path).unwrap();
        assert_eq!(read_all(&path).unwrap(), 9);
        let cut = dir.path().join("cut.mcap");
        let mut errors = 0;
        // Every length near both ends (headers, footer, summary), every
        // 17th in between (keeps the test short).
        let n = full.len();
        let lens: Vec<usize> = (0..n)
            .filter(|&l| l < 256 || l + 256 > n || l % 17 == 0)
            .collect();
        for &len in &lens {
            std::fs::write(&cut, &full[..len]).unwrap();
            match read_all(&cut) {
                Ok(n) => panic!("truncated at {len}/{} read fine ({n} msgs)", full.len()),
                Err(e) => {
                    let s = format!("{e:#}");
                    assert!(s.contains("cut.mcap"), "{s}");
                    assert!(s.contains("record"), "{s}");
                    errors += 1;
                }
            }
        }
        assert_eq!(errors, lens.len());
        // dump / info propagate the same error.
        std::fs::write(&cut, &full[..full.len() / 2]).unwrap();
        let e = info(&cut).unwrap_err().to_string();
        assert!(e.contains("truncated") || e.contains("record"), "{e}");
    }
}

#[test]
fn corrupted_bytes_give_named_errors_without_panic() {
    let dir = tempfile::tempdir().unwrap();
    let data: Vec<_> = all_kinds(20).into_iter().take(4).collect();
    for c in [McapCompression::Zstd, McapCompression::None] {
        let path = dir.path().join("ok.mcap");
        write_file(&path, &data, c);
        let full = std::fs::read(&path).unwrap();
        let bad = dir.path().join("bad.mcap");
        let mut rng = Rng(99);
        let mut failures = 0;
        for _ in 0..300 {
            let mut b = full.clone();
            let at = (rng.next() as usize) % b.len();
            b[at] ^= 1 << (rng.next() % 8);
            std::fs::write(&bad, &b).unwrap();
            // Must never panic; most flips are detected (CRCs, sizes, magic).
            if let Err(e) = read_all(&bad) {
                let s = format!("{e:#}");
                assert!(s.contains("bad.mcap"), "{s}");
                failures += 1;
            }
        }
        assert!(
            failures > 150,
            "{c:?}: only {failures} of 300 flips detected"
        );
    }
    // Bad magic.
    let p = dir.path().join("notmcap.mcap");
    std::fs::write(&p, b"hello, this is not an MCAP file at all").unwrap();
    let e = format!("{:#}", read_all(&p).unwrap_err());
    assert!(e.contains("notmcap.mcap") && e.contains("record 1"), "{e}");
    // Missing file.
    let e = format!(
        "{:#}",
        read_all(&dir.path().join("missing.mcap")).unwrap_err()
    );
    assert!(e.contains("missing.mcap"), "{e}");
}

/// A structurally valid MCAP whose railnav payloads are wrong (size, layout
/// version) is rejected with the record, channel and reason.
#[test]
fn wrong_payload_size_or_layout_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let schema = serde_json::to_vec(&raw::schema_json(MsgKind::Imu)).unwrap();
    let mut rng = Rng(5);
    let good: ImuSample = random_msg(&mut rng, 0);
    let good = good.bytes().to_vec();
    let mut old_layout = good.clone();
    old_layout[20..22].copy_from_slice(&(LAYOUT_VERSION + 1).to_le_bytes());
    for (name, payload, want) in [
        ("short.mcap", good[..95].to_vec(), "95 bytes, expected 96"),
        ("layout.mcap", old_layout, "layout version"),
    ] {
        let p = dir.path().join(name);
        let mut w =
            mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
        let sid = w
            .add_schema("railnav.ImuSample.v1", raw::RAW_ENCODING, &schema)
            .unwrap();
        let cid = w
            .add_channel(sid, "imu", raw::RAW_ENCODING, &BTreeMap::new())
            .unwrap();
        let hdr = mcap::records::MessageHeader {
            channel_id: cid,
            sequence: 0,
            log_time: 0,
            publish_time: 0,
        };
        w.write_to_known_channel(&hdr, &good).unwrap();
        w.write_to_known_channel(&hdr, &payload).unwrap();
        w.finish().unwrap();
        drop(w);
        let e = format!("{:#}", read_all(&p).unwrap_err());
        assert!(e.contains(name), "{e}");
        assert!(e.contains("message 2 on channel imu"), "{e}");
        assert!(e.contains(want), "{e}");
    }
    // A schema whose field list differs from this build is refused up front.
    let p = dir.path().join("schema.mcap");
    let mut w =
        mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    w.add_schema("railnav.ImuSample.v1", raw::RAW_ENCODING, b"{\"size\": 95}")
        .unwrap();
    w.finish().unwrap();
    drop(w);
    let e = format!("{:#}", read_all(&p).unwrap_err());
    assert!(e.contains("schema `railnav.ImuSample.v1`"), "{e}");
}

#[test]
fn dump_csv_and_json_show_exact_values() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.mcap");
    let mut rec = McapRecorder::create(&path, McapCompression::Zstd).unwrap();
    let a = rec.add_channel("imu", MsgKind::Imu).unwrap();
    let h = rec.add_channel("health", MsgKind::Health).unwrap();
    let mut imu = ImuSample::default();
    imu.header = Header {
        seq: 7,
        t_s: 1234.5,
        flags: flags::END_OF_STREAM,
        layout: LAYOUT_VERSION,
        kind: MsgKind::Imu as u16,
        sync: [3, 4],
    };
    imu.dtheta_rad = [0.1, -1e-9, f64::NAN];
    imu.dt_s = 0.005;
    rec.write(a, imu.as_msg_ref()).unwrap();
    let mut hl = Health::default();
    hl.header.layout = LAYOUT_VERSION;
    hl.header.kind = MsgKind::Health as u16;
    hl.stage[..4].copy_from_slice(b"mech");
    hl.received[0] = 42;
    rec.write(h, hl.as_msg_ref()).unwrap();
    rec.finish().unwrap();

    let mut out = Vec::new();
    assert_eq!(
        dump(&path, Some("imu"), DumpFormat::Csv, &mut out).unwrap(),
        1
    );
    let s = String::from_utf8(out).unwrap();
    let lines: Vec<&str> = s.lines().collect();
    assert_eq!(lines[0], "# kind imu");
    let cols: Vec<&str> = lines[1].split(',').collect();
    let vals: Vec<&str> = lines[2].split(',').collect();
    let get = |c: &str| vals[cols.iter().position(|x| *x == c).unwrap()];
    assert_eq!(get("channel"), "imu");
    assert_eq!(get("header.seq"), "7");
    assert_eq!(get("header.t_s"), "1234.5");
    assert_eq!(get("header.flags"), "1");
    assert_eq!(get("header.sync[1]"), "4");
    assert_eq!(get("dtheta_rad[0]"), "0.1");
    assert_eq!(get("dtheta_rad[1]"), "-1e-9");
    assert_eq!(get("dtheta_rad[2]"), "NaN");
    assert_eq!(get("dt_s"), "0.005");
    assert_eq!(get("log_time_ns"), "1234500000000");

    let mut out = Vec::new();
    assert_eq!(dump(&path, None, DumpFormat::Json, &mut out).unwrap(), 2);
    let s = String::from_utf8(out).unwrap();
    let rows: Vec<serde_json::Value> = s
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows[0]["dtheta_rad"][0], 0.1);
    assert!(rows[0]["dtheta_rad"][2].is_null());
    assert_eq!(rows[1]["stage"], "mech");
    assert_eq!(rows[1]["received"][0], 42);
    assert_eq!(rows[1]["kind"], "health");

    let e = dump(&path, Some("nope"), DumpFormat::Csv, &mut Vec::new()).unwrap_err();
    assert!(e.to_string().contains("imu, health"), "{e}");
}

/// An uncompressed chunk without CRC whose last record claims to extend past
/// the chunk: mcap 0.26 overflows on this internally; the reader reports an
/// error naming the file and record instead of panicking.
#[test]
fn record_longer_than_its_chunk_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nocrc.mcap");
    let schema = serde_json::to_vec(&raw::schema_json(MsgKind::Imu)).unwrap();
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .calculate_chunk_crcs(false)
        .create(std::io::BufWriter::new(std::fs::File::create(&p).unwrap()))
        .unwrap();
    let sid = w
        .add_schema("railnav.ImuSample.v1", raw::RAW_ENCODING, &schema)
        .unwrap();
    let cid = w
        .add_channel(sid, "imu", raw::RAW_ENCODING, &BTreeMap::new())
        .unwrap();
    let mut rng = Rng(11);
    let m: ImuSample = random_msg(&mut rng, 0);
    let hdr = mcap::records::MessageHeader {
        channel_id: cid,
        sequence: 0,
        log_time: 0,
        publish_time: 0,
    };
    w.write_to_known_channel(&hdr, m.bytes()).unwrap();
    w.write_to_known_channel(&hdr, m.bytes()).unwrap();
    w.finish().unwrap();
    drop(w);
    let mut b = std::fs::read(&p).unwrap();
    // The last message record in the chunk: opcode 0x05, length 22 + 96.
    let pat: Vec<u8> = std::iter::once(5u8)
        .chain((22u64 + 96).to_le_bytes())
        .collect();
    let at = b
        .windows(pat.len())
        .rposition(|w| w == pat.as_slice())
        .expect("message record");
    b[at + 1..at + 9].copy_from_slice(&(22u64 + 96 + 64).to_le_bytes());
    std::fs::write(&p, &b).unwrap();
    let e = format!("{:#}", read_all(&p).unwrap_err());
    assert!(e.contains("nocrc.mcap") && e.contains("record"), "{e}");
}
