//! Raw little-endian bytes of the repr(C) channel messages, and their field
//! layout as data.
//!
//! Every message struct in [`crate::msg`] is `#[repr(C)]`, explicitly padded
//! (no implicit holes: `tests/channel_layout.rs`), and contains only `f64`,
//! unsigned integers and fixed arrays of them. Hence:
//! - the in-memory bytes of a message are fully initialised and are the wire
//!   format (little-endian on every platform railnav runs on);
//! - every byte pattern of the right length is a valid value, so decoding is a
//!   length + header check followed by an unaligned copy.
//!
//! [`fields`] describes each struct as a flat list of named scalar fields
//! (offset, scalar type, shape). It is the single source of the MCAP schema
//! JSON (`railnav-raw-v1`) and of `railnav mcap dump`.

use crate::msg::*;
use core::mem::{offset_of, size_of};

/// Schema / message encoding of railnav's raw records in MCAP.
pub const RAW_ENCODING: &str = "railnav-raw-v1";

/// A message struct of the contract. Sealed: only the types of [`crate::msg`].
pub trait RawMsg: Copy + Send + 'static + sealed::Sealed {
    const KIND: MsgKind;
    fn msg_ref(&self) -> MsgRef<'_>;
}

mod sealed {
    pub trait Sealed {}
}

macro_rules! impl_raw {
    ($($variant:ident $ty:ident;)*) => {
        $(
            impl sealed::Sealed for $ty {}
            impl RawMsg for $ty {
                const KIND: MsgKind = MsgKind::$variant;
                fn msg_ref(&self) -> MsgRef<'_> { MsgRef::$variant(self) }
            }
        )*
    };
}

impl_raw! {
    Imu ImuSample;
    Gnss GnssFix;
    Odo OdoSample;
    Nav NavState;
    FilterEpoch FilterEpoch;
    Correction Correction;
    Smoothed SmoothedState;
    Accuracy AccuracyReport;
    Irregularity IrregularityEvent;
    Health Health;
}

fn bytes_of<T: RawMsg>(x: &T) -> &[u8] {
    // SAFETY: T is one of the repr(C) message structs, which are explicitly
    // padded (no uninitialised bytes; checked by tests/channel_layout.rs) and
    // contain no pointers.
    unsafe { core::slice::from_raw_parts((x as *const T).cast::<u8>(), size_of::<T>()) }
}

/// The raw bytes of a message (its in-memory repr(C) representation).
pub fn msg_bytes(m: MsgRef<'_>) -> &[u8] {
    match m {
        MsgRef::Imu(x) => bytes_of(x),
        MsgRef::Gnss(x) => bytes_of(x),
        MsgRef::Odo(x) => bytes_of(x),
        MsgRef::Nav(x) => bytes_of(x),
        MsgRef::FilterEpoch(x) => bytes_of(x),
        MsgRef::Correction(x) => bytes_of(x),
        MsgRef::Smoothed(x) => bytes_of(x),
        MsgRef::Accuracy(x) => bytes_of(x),
        MsgRef::Irregularity(x) => bytes_of(x),
        MsgRef::Health(x) => bytes_of(x),
    }
}

/// Size in bytes of the struct of `kind`.
pub fn kind_size(kind: MsgKind) -> usize {
    match kind {
        MsgKind::Imu => size_of::<ImuSample>(),
        MsgKind::Gnss => size_of::<GnssFix>(),
        MsgKind::Odo => size_of::<OdoSample>(),
        MsgKind::Nav => size_of::<NavState>(),
        MsgKind::FilterEpoch => size_of::<FilterEpoch>(),
        MsgKind::Correction => size_of::<Correction>(),
        MsgKind::Smoothed => size_of::<SmoothedState>(),
        MsgKind::Accuracy => size_of::<AccuracyReport>(),
        MsgKind::Irregularity => size_of::<IrregularityEvent>(),
        MsgKind::Health => size_of::<Health>(),
    }
}

/// The iceoryx2 type name of `kind` (the `#[type_name]` of its struct).
pub fn kind_type_name(kind: MsgKind) -> &'static str {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: type_name() only returns the static name given by #[type_name].
    unsafe {
        match kind {
            MsgKind::Imu => <ImuSample as ZeroCopySend>::type_name(),
            MsgKind::Gnss => <GnssFix as ZeroCopySend>::type_name(),
            MsgKind::Odo => <OdoSample as ZeroCopySend>::type_name(),
            MsgKind::Nav => <NavState as ZeroCopySend>::type_name(),
            MsgKind::FilterEpoch => <FilterEpoch as ZeroCopySend>::type_name(),
            MsgKind::Correction => <Correction as ZeroCopySend>::type_name(),
            MsgKind::Smoothed => <SmoothedState as ZeroCopySend>::type_name(),
            MsgKind::Accuracy => <AccuracyReport as ZeroCopySend>::type_name(),
            MsgKind::Irregularity => <IrregularityEvent as ZeroCopySend>::type_name(),
            MsgKind::Health => <Health as ZeroCopySend>::type_name(),
        }
    }
}

/// The kind whose iceoryx2 type name is `name`.
pub fn kind_from_type_name(name: &str) -> Option<MsgKind> {
    MsgKind::ALL
        .iter()
        .copied()
        .find(|k| kind_type_name(*k) == name)
}

/// The kind with discriminant `id` (the header's `kind` field).
pub fn kind_from_id(id: u16) -> Option<MsgKind> {
    MsgKind::ALL.iter().copied().find(|k| *k as u16 == id)
}

/// Why raw bytes could not be reinterpreted as a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("{got} bytes, expected {expected} for a `{kind}` message")]
    Size {
        kind: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("layout version {got} in the header, this railnav reads version {expected}")]
    Layout { got: u16, expected: u16 },
    #[error("header kind {got} ({got_name}), expected {expected} (`{kind}`)")]
    Kind {
        kind: &'static str,
        got: u16,
        got_name: &'static str,
        expected: u16,
    },
}

/// The header of raw message bytes (every message starts with one), if long enough.
pub fn peek_header(bytes: &[u8]) -> Option<Header> {
    if bytes.len() < size_of::<Header>() {
        return None;
    }
    // SAFETY: Header is repr(C) plain data; every bit pattern is valid; the
    // length was checked; read_unaligned has no alignment requirement.
    Some(unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<Header>()) })
}

/// Checks that `bytes` are a message of `kind` of this layout version.
pub fn check(kind: MsgKind, bytes: &[u8]) -> Result<(), DecodeError> {
    let expected = kind_size(kind);
    if bytes.len() != expected {
        return Err(DecodeError::Size {
            kind: kind.name(),
            got: bytes.len(),
            expected,
        });
    }
    let h = peek_header(bytes).expect("every message is longer than its header");
    if h.layout != LAYOUT_VERSION {
        return Err(DecodeError::Layout {
            got: h.layout,
            expected: LAYOUT_VERSION,
        });
    }
    if h.kind != kind as u16 {
        return Err(DecodeError::Kind {
            kind: kind.name(),
            got: h.kind,
            got_name: kind_from_id(h.kind).map(|k| k.name()).unwrap_or("unknown"),
            expected: kind as u16,
        });
    }
    Ok(())
}

/// Reinterprets raw bytes as a `T` after [`check`]ing size, layout version and kind.
pub fn decode<T: RawMsg>(bytes: &[u8]) -> Result<T, DecodeError> {
    check(T::KIND, bytes)?;
    // SAFETY: T is a sealed repr(C) plain-data message: every bit pattern of
    // size_of::<T>() bytes is a valid T (f64, unsigned integers and arrays of
    // them only). The length was checked; read_unaligned needs no alignment.
    Ok(unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) })
}

/// Storage for one decoded message of every kind, reused from message to
/// message (no allocation per message; `FilterEpoch` is 11 KB).
#[derive(Debug, Clone, Default)]
pub struct MsgSlots {
    imu: ImuSample,
    gnss: GnssFix,
    odo: OdoSample,
    nav: NavState,
    filter_epoch: Box<FilterEpoch>,
    correction: Correction,
    smoothed: SmoothedState,
    accuracy: AccuracyReport,
    irregularity: IrregularityEvent,
    health: Health,
}

impl MsgSlots {
    /// Decodes `bytes` as `kind` into this storage and borrows the result.
    pub fn decode(&mut self, kind: MsgKind, bytes: &[u8]) -> Result<MsgRef<'_>, DecodeError> {
        fn put<'a, T: RawMsg>(slot: &'a mut T, bytes: &[u8]) -> Result<MsgRef<'a>, DecodeError> {
            *slot = decode::<T>(bytes)?;
            Ok(slot.msg_ref())
        }
        match kind {
            MsgKind::Imu => put(&mut self.imu, bytes),
            MsgKind::Gnss => put(&mut self.gnss, bytes),
            MsgKind::Odo => put(&mut self.odo, bytes),
            MsgKind::Nav => put(&mut self.nav, bytes),
            MsgKind::FilterEpoch => put(&mut *self.filter_epoch, bytes),
            MsgKind::Correction => put(&mut self.correction, bytes),
            MsgKind::Smoothed => put(&mut self.smoothed, bytes),
            MsgKind::Accuracy => put(&mut self.accuracy, bytes),
            MsgKind::Irregularity => put(&mut self.irregularity, bytes),
            MsgKind::Health => put(&mut self.health, bytes),
        }
    }
}

// ---------------------------------------------------------------------------
// Field layout as data
// ---------------------------------------------------------------------------

/// Scalar type of a field element.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    U8,
    U16,
    U32,
    U64,
    F64,
    /// NUL-padded UTF-8 text stored in a `u8` array.
    Utf8,
}

impl Scalar {
    pub fn size(self) -> usize {
        match self {
            Scalar::U8 | Scalar::Utf8 => 1,
            Scalar::U16 => 2,
            Scalar::U32 => 4,
            Scalar::U64 | Scalar::F64 => 8,
        }
    }
    /// Name used in the schema JSON (and numpy-like consumers).
    pub fn name(self) -> &'static str {
        match self {
            Scalar::U8 => "u8",
            Scalar::U16 => "u16",
            Scalar::U32 => "u32",
            Scalar::U64 => "u64",
            Scalar::F64 => "f64",
            Scalar::Utf8 => "utf8",
        }
    }
}

/// One named field of a flattened message struct.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldDesc {
    /// Dotted path, e.g. `header.t_s`, `nav.lat_rad`.
    pub name: String,
    pub scalar: Scalar,
    /// Byte offset from the start of the message.
    pub offset: usize,
    /// Array shape, row-major as declared in Rust/C (`[]` = scalar).
    pub shape: Vec<usize>,
}

impl FieldDesc {
    pub fn count(&self) -> usize {
        self.shape.iter().product()
    }
    pub fn size(&self) -> usize {
        self.count() * self.scalar.size()
    }
    /// Padding fields (`_pad`, `_pad2`): part of the layout, not of the data.
    pub fn is_padding(&self) -> bool {
        self.name.rsplit('.').next().unwrap_or("").starts_with('_')
    }
}

macro_rules! push {
    ($v:ident, $base:expr, $prefix:expr, $t:ty, $f:ident, $s:ident $(, $d:expr)*) => {
        $v.push(FieldDesc {
            name: format!("{}{}", $prefix, stringify!($f)),
            scalar: Scalar::$s,
            offset: $base + offset_of!($t, $f),
            shape: vec![$($d),*],
        })
    };
}

fn header_fields(v: &mut Vec<FieldDesc>, base: usize, prefix: &str) {
    let p = format!("{prefix}header.");
    push!(v, base, p, Header, seq, U64);
    push!(v, base, p, Header, t_s, F64);
    push!(v, base, p, Header, flags, U32);
    push!(v, base, p, Header, layout, U16);
    push!(v, base, p, Header, kind, U16);
    push!(v, base, p, Header, sync, U32, 2);
}

fn nav_fields(v: &mut Vec<FieldDesc>, base: usize, prefix: &str) {
    header_fields(v, base + offset_of!(NavState, header), prefix);
    let p = prefix;
    push!(v, base, p, NavState, lat_rad, F64);
    push!(v, base, p, NavState, lon_rad, F64);
    push!(v, base, p, NavState, h_m, F64);
    push!(v, base, p, NavState, vel_ned_mps, F64, 3);
    push!(v, base, p, NavState, att_rpy_rad, F64, 3);
    push!(v, base, p, NavState, q_nb, F64, 4);
    push!(v, base, p, NavState, pos_std_ned_m, F64, 3);
    push!(v, base, p, NavState, vel_std_ned_mps, F64, 3);
    push!(v, base, p, NavState, att_std_rad, F64, 3);
    push!(v, base, p, NavState, omega_ib_b_radps, F64, 3);
    push!(v, base, p, NavState, f_b_mps2, F64, 3);
    push!(v, base, p, NavState, dist_m, F64);
    push!(v, base, p, NavState, status, U32);
    push!(v, base, p, NavState, _pad, U32);
}

/// The flattened field list of `kind`, in declaration (= offset) order.
pub fn fields(kind: MsgKind) -> Vec<FieldDesc> {
    let mut v = Vec::new();
    let p = "";
    match kind {
        MsgKind::Imu => {
            header_fields(&mut v, 0, p);
            push!(v, 0, p, ImuSample, dtheta_rad, F64, 3);
            push!(v, 0, p, ImuSample, dvel_mps, F64, 3);
            push!(v, 0, p, ImuSample, dt_s, F64);
            push!(v, 0, p, ImuSample, status, U32);
            push!(v, 0, p, ImuSample, _pad, U32);
        }
        MsgKind::Gnss => {
            header_fields(&mut v, 0, p);
            push!(v, 0, p, GnssFix, lat_rad, F64);
            push!(v, 0, p, GnssFix, lon_rad, F64);
            push!(v, 0, p, GnssFix, h_m, F64);
            push!(v, 0, p, GnssFix, pos_std_ned_m, F64, 3);
            push!(v, 0, p, GnssFix, vel_ned_mps, F64, 3);
            push!(v, 0, p, GnssFix, vel_std_ned_mps, F64, 3);
            push!(v, 0, p, GnssFix, has_vel, U8);
            push!(v, 0, p, GnssFix, quality, U8);
            push!(v, 0, p, GnssFix, n_sats, U8);
            push!(v, 0, p, GnssFix, _pad, U8, 5);
        }
        MsgKind::Odo => {
            header_fields(&mut v, 0, p);
            push!(v, 0, p, OdoSample, ddist_m, F64);
            push!(v, 0, p, OdoSample, dt_s, F64);
            push!(v, 0, p, OdoSample, speed_mps, F64);
            push!(v, 0, p, OdoSample, status, U32);
            push!(v, 0, p, OdoSample, _pad, U32);
        }
        MsgKind::Nav => nav_fields(&mut v, 0, p),
        MsgKind::FilterEpoch => {
            header_fields(&mut v, 0, p);
            push!(v, 0, p, FilterEpoch, dt_s, F64);
            push!(v, 0, p, FilterEpoch, lat_rad, F64);
            push!(v, 0, p, FilterEpoch, lon_rad, F64);
            push!(v, 0, p, FilterEpoch, h_m, F64);
            push!(v, 0, p, FilterEpoch, vel_ned_mps, F64, 3);
            push!(v, 0, p, FilterEpoch, q_nb, F64, 4);
            push!(v, 0, p, FilterEpoch, gyro_bias_radps, F64, 3);
            push!(v, 0, p, FilterEpoch, acc_bias_mps2, F64, 3);
            push!(v, 0, p, FilterEpoch, gyro_scale, F64, 3);
            push!(v, 0, p, FilterEpoch, acc_scale, F64, 3);
            push!(v, 0, p, FilterEpoch, x_minus, F64, N_STATES);
            push!(v, 0, p, FilterEpoch, x_plus, F64, N_STATES);
            push!(v, 0, p, FilterEpoch, dx_fed_back, F64, N_STATES);
            // Column-major 21x21: the flat index is col * 21 + row.
            push!(v, 0, p, FilterEpoch, p_minus, F64, N_STATES_SQ);
            push!(v, 0, p, FilterEpoch, p_plus, F64, N_STATES_SQ);
            push!(v, 0, p, FilterEpoch, phi, F64, N_STATES_SQ);
            push!(v, 0, p, FilterEpoch, dist_m, F64);
            push!(v, 0, p, FilterEpoch, status, U32);
            push!(v, 0, p, FilterEpoch, _pad, U32);
        }
        MsgKind::Correction => {
            header_fields(&mut v, 0, p);
            push!(v, 0, p, Correction, slot, U64);
            push!(v, 0, p, Correction, t_apply_s, F64);
            push!(v, 0, p, Correction, dx, F64, N_STATES);
        }
        MsgKind::Smoothed => {
            nav_fields(&mut v, offset_of!(SmoothedState, nav), "nav.");
            push!(v, 0, p, SmoothedState, lag_s, F64);
            push!(v, 0, p, SmoothedState, gyro_bias_radps, F64, 3);
            push!(v, 0, p, SmoothedState, acc_bias_mps2, F64, 3);
        }
        MsgKind::Accuracy => {
            header_fields(&mut v, 0, p);
            push!(v, 0, p, AccuracyReport, chainage_start_m, F64);
            push!(v, 0, p, AccuracyReport, chainage_end_m, F64);
            push!(v, 0, p, AccuracyReport, scales_m, F64, N_SCALES);
            push!(v, 0, p, AccuracyReport, sigma1_m, F64, 3, N_SCALES);
            push!(v, 0, p, AccuracyReport, adev_m, F64, 3, N_SCALES);
            push!(v, 0, p, AccuracyReport, rms_m, F64, 3);
            push!(v, 0, p, AccuracyReport, sigma1_limit_m, F64);
            push!(v, 0, p, AccuracyReport, adev_limit_m, F64);
            push!(v, 0, p, AccuracyReport, n_points, U32);
            push!(v, 0, p, AccuracyReport, with_reference, U8);
            push!(v, 0, p, AccuracyReport, exceed_mask, U8);
            push!(v, 0, p, AccuracyReport, _pad, U8, 2);
        }
        MsgKind::Irregularity => {
            header_fields(&mut v, 0, p);
            push!(v, 0, p, IrregularityEvent, chainage_m, F64);
            push!(v, 0, p, IrregularityEvent, lat_rad, F64);
            push!(v, 0, p, IrregularityEvent, lon_rad, F64);
            push!(v, 0, p, IrregularityEvent, h_m, F64);
            push!(v, 0, p, IrregularityEvent, value_m, F64);
            push!(v, 0, p, IrregularityEvent, limit_m, F64);
            push!(v, 0, p, IrregularityEvent, indicator, U8);
            push!(v, 0, p, IrregularityEvent, channel, U8);
            push!(v, 0, p, IrregularityEvent, _pad, U8, 6);
        }
        MsgKind::Health => {
            header_fields(&mut v, 0, p);
            push!(v, 0, p, Health, stage, Utf8, 32);
            push!(v, 0, p, Health, pid, U32);
            push!(v, 0, p, Health, state, U8);
            push!(v, 0, p, Health, n_inputs, U8);
            push!(v, 0, p, Health, n_outputs, U8);
            push!(v, 0, p, Health, _pad, U8);
            push!(v, 0, p, Health, received, U64, MAX_PORTS);
            push!(v, 0, p, Health, gap_msgs, U64, MAX_PORTS);
            push!(v, 0, p, Health, published, U64, MAX_PORTS);
            push!(v, 0, p, Health, undelivered, U64, MAX_PORTS);
            push!(v, 0, p, Health, rejected, U64);
            push!(v, 0, p, Health, restarts, U32);
            push!(v, 0, p, Health, _pad2, U32);
        }
    }
    v
}

/// The schema document of `kind` (MCAP schema data, encoding [`RAW_ENCODING`]).
pub fn schema_json(kind: MsgKind) -> serde_json::Value {
    let fields: Vec<serde_json::Value> = fields(kind)
        .iter()
        .map(|f| {
            serde_json::json!({
                "name": f.name,
                "type": f.scalar.name(),
                "offset": f.offset,
                "shape": f.shape,
            })
        })
        .collect();
    serde_json::json!({
        "encoding": RAW_ENCODING,
        "type_name": kind_type_name(kind),
        "kind": kind.name(),
        "kind_id": kind as u16,
        "layout_version": LAYOUT_VERSION,
        "size": kind_size(kind),
        "endianness": "little",
        "matrix_order": "column-major (21x21: index = col * 21 + row)",
        "c_header": "include/railnav_channels.h",
        "fields": fields,
    })
}

/// One scalar element of a field read from raw bytes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    U(u64),
    F(f64),
}

/// Reads element `i` of field `f` from message bytes (little-endian).
/// `bytes` must hold the whole message (callers [`check`] first).
pub fn read_elem(f: &FieldDesc, bytes: &[u8], i: usize) -> Option<Value> {
    let at = f.offset + i * f.scalar.size();
    let b = bytes.get(at..at + f.scalar.size())?;
    Some(match f.scalar {
        Scalar::U8 | Scalar::Utf8 => Value::U(b[0] as u64),
        Scalar::U16 => Value::U(u16::from_le_bytes([b[0], b[1]]) as u64),
        Scalar::U32 => Value::U(u32::from_le_bytes(b.try_into().ok()?) as u64),
        Scalar::U64 => Value::U(u64::from_le_bytes(b.try_into().ok()?)),
        Scalar::F64 => Value::F(f64::from_le_bytes(b.try_into().ok()?)),
    })
}

/// The text of a [`Scalar::Utf8`] field (up to the first NUL; lossy).
pub fn read_text(f: &FieldDesc, bytes: &[u8]) -> String {
    let b = bytes.get(f.offset..f.offset + f.size()).unwrap_or(&[]);
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_size<F>(_: *const F) -> usize {
        size_of::<F>()
    }

    #[test]
    fn field_lists_tile_every_struct_exactly() {
        for kind in MsgKind::ALL {
            let fs = fields(kind);
            let mut end = 0;
            for f in &fs {
                assert_eq!(f.offset, end, "{kind:?}: gap or overlap before {}", f.name);
                end = f.offset + f.size();
            }
            assert_eq!(
                end,
                kind_size(kind),
                "{kind:?}: fields do not fill the struct"
            );
        }
    }

    #[test]
    fn field_scalar_types_match_rust() {
        // Spot-check the element sizes against the Rust field types (the
        // tiling test above already pins offsets and total sizes).
        let u = core::mem::MaybeUninit::<Health>::uninit();
        let p = u.as_ptr();
        // SAFETY: addr_of! creates no reference to uninitialised memory.
        let pid = field_size(unsafe { core::ptr::addr_of!((*p).pid) });
        let f = fields(MsgKind::Health);
        let d = f.iter().find(|f| f.name == "pid").unwrap();
        assert_eq!(d.size(), pid);
        let a = fields(MsgKind::Accuracy);
        let s = a.iter().find(|f| f.name == "sigma1_m").unwrap();
        assert_eq!(s.shape, vec![3, N_SCALES]);
        assert_eq!(s.offset, offset_of!(AccuracyReport, sigma1_m));
        let sm = fields(MsgKind::Smoothed);
        let t = sm.iter().find(|f| f.name == "nav.header.t_s").unwrap();
        assert_eq!(t.offset, 8);
    }

    fn stamped<T: RawMsg + Default>() -> T {
        let mut x = T::default();
        // SAFETY (test): header at offset 0 of every message.
        let h = unsafe { &mut *((&mut x as *mut T).cast::<Header>()) };
        h.layout = LAYOUT_VERSION;
        h.kind = T::KIND as u16;
        h.t_s = 12.5;
        x
    }

    #[test]
    fn decode_checks_size_layout_and_kind() {
        let imu: ImuSample = stamped();
        let b = msg_bytes(imu.msg_ref()).to_vec();
        assert_eq!(decode::<ImuSample>(&b).unwrap(), imu);
        assert!(matches!(
            decode::<ImuSample>(&b[..95]),
            Err(DecodeError::Size {
                got: 95,
                expected: 96,
                ..
            })
        ));
        let mut bad = b.clone();
        bad[20] = 7; // layout
        assert!(matches!(
            decode::<ImuSample>(&bad),
            Err(DecodeError::Layout { got: 7, .. })
        ));
        let mut bad = b.clone();
        bad[22] = MsgKind::Gnss as u8; // kind
        let e = decode::<ImuSample>(&bad).unwrap_err();
        assert!(e.to_string().contains("gnss"), "{e}");
        // A GnssFix is larger: decoding it as IMU fails on size.
        let g: GnssFix = stamped();
        assert!(decode::<ImuSample>(msg_bytes(g.msg_ref())).is_err());
    }

    #[test]
    fn read_elem_reads_little_endian_values() {
        let mut imu: ImuSample = stamped();
        imu.dvel_mps = [1.0, -2.5, 3.25];
        imu.status = 0xdead_beef;
        let b = msg_bytes(imu.msg_ref());
        let f = fields(MsgKind::Imu);
        let dv = f.iter().find(|f| f.name == "dvel_mps").unwrap();
        assert_eq!(read_elem(dv, b, 1), Some(Value::F(-2.5)));
        let st = f.iter().find(|f| f.name == "status").unwrap();
        assert_eq!(read_elem(st, b, 0), Some(Value::U(0xdead_beef)));
        let t = f.iter().find(|f| f.name == "header.t_s").unwrap();
        assert_eq!(read_elem(t, b, 0), Some(Value::F(12.5)));
    }

    #[test]
    fn type_names_round_trip() {
        for k in MsgKind::ALL {
            assert_eq!(kind_from_type_name(kind_type_name(k)), Some(k));
            assert_eq!(kind_from_id(k as u16), Some(k));
            assert!(kind_type_name(k).starts_with("railnav."));
        }
    }
}
