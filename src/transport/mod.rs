//! Transports that drive stages: `shm` (iceoryx2, one process per stage) and
//! `inproc` (crossbeam, one thread per stage). Both carry the message types of
//! [`crate::msg`] generically over [`crate::msg::Message`].

pub mod counters;
pub mod driver;
pub mod inproc;
pub mod shm;
pub mod spin;
