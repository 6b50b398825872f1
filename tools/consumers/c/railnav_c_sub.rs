//! `librailnav_c_sub.so`: a tiny C ABI over railnav's own iceoryx2 service
//! helper, so that C programs can subscribe live to a railnav channel.
//!
//! The official iceoryx2 C binding (`iceoryx2-ffi-c`) is not published on
//! crates.io for 0.10 (only `iceoryx2-ffi` 0.4.1 is), and building it needs
//! cmake; this shim instead links the same iceoryx2 0.10 crate railnav uses and
//! opens services through `transport::shm::open_channel`, so the settings are
//! exactly the pipeline's. Header: `tools/consumers/c/railnav_sub.h`.
//!
//! Build: `cargo build --example railnav_c_sub` ->
//! `target/debug/examples/librailnav_c_sub.so`.

use std::ffi::{c_char, c_int, CStr};
use std::path::Path;

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use railnav::msg::Message;
use railnav::pipeline::file::{Overflow, Pipeline, HEALTH_CHANNEL};
use railnav::transport::shm::{create_node, open_channel, ChannelDesc, ShmChannel};

trait AnySub {
    /// Ok(Some(n)): n bytes copied; Ok(None): nothing pending.
    fn receive_into(&mut self, buf: &mut [u8]) -> anyhow::Result<Option<usize>>;
}

struct Sub<T: Message> {
    sub: Subscriber<ipc::Service, T, ()>,
    _ch: ShmChannel<T>,
    service: String,
}

impl<T: Message> AnySub for Sub<T> {
    fn receive_into(&mut self, buf: &mut [u8]) -> anyhow::Result<Option<usize>> {
        let s = match self.sub.receive() {
            Ok(Some(s)) => s,
            Ok(None) => return Ok(None),
            Err(e) => anyhow::bail!("receive on `{}`: {e:?}", self.service),
        };
        let b = s.payload().bytes();
        anyhow::ensure!(
            buf.len() >= b.len(),
            "buffer of {} bytes, message needs {}",
            buf.len(),
            b.len()
        );
        buf[..b.len()].copy_from_slice(b);
        Ok(Some(b.len()))
    }
}

pub struct RailnavSub {
    inner: Box<dyn AnySub>,
    kind: u16,
    size: usize,
    _node: Node<ipc::Service>,
    last_error: std::ffi::CString,
}

fn open(pipeline: &Path, channel: &str, direct: bool) -> anyhow::Result<RailnavSub> {
    let p = Pipeline::load(pipeline, false).map_err(|e| anyhow::anyhow!("{e}"))?;
    let desc = if channel == HEALTH_CHANNEL {
        ChannelDesc::health(&p)
    } else if direct {
        let d = ChannelDesc::data(&p, channel)?;
        anyhow::ensure!(
            d.overflow == Overflow::DropOldest,
            "channel `{channel}` is `{}`: subscribe to its tap instead (direct = 0)",
            d.overflow.name()
        );
        d
    } else {
        let c = p
            .channels
            .get(channel)
            .ok_or_else(|| anyhow::anyhow!("no channel `{channel}` in {}", pipeline.display()))?;
        anyhow::ensure!(c.tap, "channel `{channel}` has no tap (tap = false)");
        ChannelDesc::tap(&p, channel)?
    };
    let node = create_node(&format!("railnav.c_consumer.{}", std::process::id()))?;
    let inner: Box<dyn AnySub> = railnav::with_msg_type!(desc.kind, T => {
        let ch = open_channel::<T>(&node, &desc)?;
        let sub = ch
            .pubsub
            .subscriber_builder()
            .buffer_size(desc.buffer)
            .create()
            .map_err(|e| anyhow::anyhow!("create subscriber on `{}`: {e:?}", desc.service))?;
        let _ = sub.receive(); // attach now (start-up loss, shared notes)
        Box::new(Sub::<T> { sub, _ch: ch, service: desc.service.clone() })
    });
    Ok(RailnavSub {
        inner,
        kind: desc.kind as u16,
        size: desc.kind.size(),
        _node: node,
        last_error: std::ffi::CString::default(),
    })
}

fn write_err(err: *mut c_char, err_len: usize, msg: &str) {
    if err.is_null() || err_len == 0 {
        return;
    }
    let b = msg.as_bytes();
    let n = b.len().min(err_len - 1);
    // SAFETY: the caller gives a writable buffer of err_len bytes.
    unsafe {
        std::ptr::copy_nonoverlapping(b.as_ptr(), err.cast::<u8>(), n);
        *err.add(n) = 0;
    }
}

/// Opens the consumer subscription of `channel` of the pipeline in file
/// `pipeline_toml`. Returns NULL on error (message in `err`).
#[no_mangle]
pub extern "C" fn railnav_sub_open(
    pipeline_toml: *const c_char,
    channel: *const c_char,
    direct: c_int,
    err: *mut c_char,
    err_len: usize,
) -> *mut RailnavSub {
    let r = std::panic::catch_unwind(|| -> anyhow::Result<RailnavSub> {
        anyhow::ensure!(
            !pipeline_toml.is_null() && !channel.is_null(),
            "NULL argument"
        );
        // SAFETY: NUL-terminated strings from the caller.
        let p = unsafe { CStr::from_ptr(pipeline_toml) }.to_str()?;
        let c = unsafe { CStr::from_ptr(channel) }.to_str()?;
        open(Path::new(p), c, direct != 0)
    });
    match r {
        Ok(Ok(s)) => Box::into_raw(Box::new(s)),
        Ok(Err(e)) => {
            write_err(err, err_len, &format!("{e:#}"));
            std::ptr::null_mut()
        }
        Err(_) => {
            write_err(err, err_len, "internal error (panic) in railnav_sub_open");
            std::ptr::null_mut()
        }
    }
}

/// RAILNAV_KIND_* of the subscription.
#[no_mangle]
pub extern "C" fn railnav_sub_kind(s: *const RailnavSub) -> u16 {
    // SAFETY: a pointer from railnav_sub_open.
    unsafe { s.as_ref() }.map(|s| s.kind).unwrap_or(0)
}

/// sizeof the message struct of the subscription.
#[no_mangle]
pub extern "C" fn railnav_sub_msg_size(s: *const RailnavSub) -> usize {
    // SAFETY: a pointer from railnav_sub_open.
    unsafe { s.as_ref() }.map(|s| s.size).unwrap_or(0)
}

/// Copies the next message into `buf`: 1 = copied, 0 = nothing pending,
/// -1 = error (text from railnav_sub_last_error).
#[no_mangle]
pub extern "C" fn railnav_sub_receive(s: *mut RailnavSub, buf: *mut u8, buf_len: usize) -> c_int {
    // SAFETY: a pointer from railnav_sub_open.
    let Some(s) = (unsafe { s.as_mut() }) else {
        return -1;
    };
    if buf.is_null() {
        s.last_error = c"NULL buffer".into();
        return -1;
    }
    // SAFETY: the caller gives a writable buffer of buf_len bytes.
    let b = unsafe { std::slice::from_raw_parts_mut(buf, buf_len) };
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| s.inner.receive_into(b))) {
        Ok(Ok(Some(_))) => 1,
        Ok(Ok(None)) => 0,
        Ok(Err(e)) => {
            s.last_error =
                std::ffi::CString::new(format!("{e:#}").replace('\0', " ")).unwrap_or_default();
            -1
        }
        Err(_) => {
            s.last_error = c"internal error (panic) in railnav_sub_receive".into();
            -1
        }
    }
}

/// The last error of `s` (valid until the next call on `s`).
#[no_mangle]
pub extern "C" fn railnav_sub_last_error(s: *const RailnavSub) -> *const c_char {
    // SAFETY: a pointer from railnav_sub_open.
    let Some(s) = (unsafe { s.as_ref() }) else {
        return c"invalid handle".as_ptr();
    };
    s.last_error.as_ptr()
}

/// Closes the subscription.
#[no_mangle]
pub extern "C" fn railnav_sub_close(s: *mut RailnavSub) {
    if !s.is_null() {
        // SAFETY: a pointer from railnav_sub_open, closed once.
        drop(unsafe { Box::from_raw(s) });
    }
}
