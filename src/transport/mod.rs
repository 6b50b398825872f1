//! Transports that drive stages: `shm` (iceoryx2, one process per stage) and
//! `inproc` (crossbeam, one thread per stage).
