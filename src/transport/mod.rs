//! Transports that drive stages: `shm` (iceoryx2, one process per stage) and
//! `inproc` (crossbeam, one thread per stage).

pub mod counters;
pub mod driver;
pub mod fault;
pub mod inproc;
pub mod shm;
pub mod spin;

use crate::msg::*;

/// A channel message type: the link between [`MsgKind`], the repr(C) struct and
/// [`MsgRef`]. Implemented for every type of the message contract.
pub trait Message:
    Copy + Default + core::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Send + 'static
{
    const KIND: MsgKind;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
    fn as_msg_ref(&self) -> MsgRef<'_>;
    fn from_msg_ref<'a>(m: MsgRef<'a>) -> Option<&'a Self>;
}

macro_rules! impl_message {
    ($($variant:ident $ty:ident $($hdr:ident).+;)*) => {
        $(
            impl Message for $ty {
                const KIND: MsgKind = MsgKind::$variant;
                fn header(&self) -> &Header { &self.$($hdr).+ }
                fn header_mut(&mut self) -> &mut Header { &mut self.$($hdr).+ }
                fn as_msg_ref(&self) -> MsgRef<'_> { MsgRef::$variant(self) }
                fn from_msg_ref<'a>(m: MsgRef<'a>) -> Option<&'a Self> {
                    match m { MsgRef::$variant(x) => Some(x), _ => None }
                }
            }
        )*
    };
}

impl_message! {
    Imu ImuSample header;
    Gnss GnssFix header;
    Odo OdoSample header;
    Nav NavState header;
    FilterEpoch FilterEpoch header;
    Correction Correction header;
    Smoothed SmoothedState nav.header;
    Accuracy AccuracyReport header;
    Irregularity IrregularityEvent header;
    Health Health header;
}

/// Call `$m!(Variant, Type)` style dispatch: expands `$body` with `$T` bound to
/// the struct type of `$kind`.
#[macro_export]
macro_rules! with_msg_type {
    ($kind:expr, $T:ident => $body:expr) => {{
        use $crate::msg::*;
        match $kind {
            MsgKind::Imu => {
                type $T = ImuSample;
                $body
            }
            MsgKind::Gnss => {
                type $T = GnssFix;
                $body
            }
            MsgKind::Odo => {
                type $T = OdoSample;
                $body
            }
            MsgKind::Nav => {
                type $T = NavState;
                $body
            }
            MsgKind::FilterEpoch => {
                type $T = FilterEpoch;
                $body
            }
            MsgKind::Correction => {
                type $T = Correction;
                $body
            }
            MsgKind::Smoothed => {
                type $T = SmoothedState;
                $body
            }
            MsgKind::Accuracy => {
                type $T = AccuracyReport;
                $body
            }
            MsgKind::Irregularity => {
                type $T = IrregularityEvent;
                $body
            }
            MsgKind::Health => {
                type $T = Health;
                $body
            }
        }
    }};
}

/// The raw bytes of a message (repr(C), explicitly padded: no uninitialised
/// holes), used by binary sinks and the equivalence test.
pub fn msg_bytes(m: MsgRef<'_>) -> &[u8] {
    fn b<T: Message>(x: &T) -> &[u8] {
        // SAFETY: T is repr(C) with explicit padding fields, Copy, no pointers;
        // every byte is initialised.
        unsafe {
            core::slice::from_raw_parts((x as *const T).cast::<u8>(), core::mem::size_of::<T>())
        }
    }
    match m {
        MsgRef::Imu(x) => b(x),
        MsgRef::Gnss(x) => b(x),
        MsgRef::Odo(x) => b(x),
        MsgRef::Nav(x) => b(x),
        MsgRef::FilterEpoch(x) => b(x),
        MsgRef::Correction(x) => b(x),
        MsgRef::Smoothed(x) => b(x),
        MsgRef::Accuracy(x) => b(x),
        MsgRef::Irregularity(x) => b(x),
        MsgRef::Health(x) => b(x),
    }
}
