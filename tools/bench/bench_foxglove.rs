//! The `foxglove_server` stage under a 200 Hz navigation stream:
//! `cargo run --release --example bench_foxglove -- [--seconds S] [--reps R] [--rate HZ]`.
//!
//! In one process: the stage (built as a pipeline builds it, on a loopback
//! port) gets `nav.filter` NavState messages at `rate` Hz through its
//! `on_message`, as the stage loop delivers them; 1 and then 3 viewers
//! (tungstenite clients speaking `foxglove.websocket.v1`) subscribe to
//! `/nav.filter`, `/nav.filter/fix` and `/nav.filter/pose` and read as fast as
//! they can. Per run it prints:
//! - server CPU: user+system time of the stage's thread and the server's own
//!   threads (`foxglove-*`, from /proc/self/task) per wall second, in % of
//!   one core; the viewers' threads are not counted;
//! - latency from the stage's `on_message` to the viewer's socket read of
//!   the `/nav.filter` message (p50, p99, max), over every viewer;
//! - messages sent and dropped per viewer (from the stage's counts).
//!
//! Then the medians over the reps, the worst run, and the ratio 3 viewers /
//! 1 viewer of the CPU medians (same minute).

use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use railnav::io::foxglove::server::ServerConfig;
use railnav::msg::*;
use railnav::stages::api::{Output, Stage};
use railnav::stages::foxglove_server::FoxgloveServer;
use tungstenite::Message;

struct NoOut;
impl Output for NoOut {
    fn publish(&mut self, _port: usize, _msg: MsgRef<'_>) {}
}

/// user+system ticks of this process's threads whose name starts with one
/// of `prefixes` (or the main thread when `main`).
fn thread_ticks(prefixes: &[&str], main_tid: i32) -> u64 {
    let mut total = 0;
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    for e in dir.flatten() {
        let tid: i32 = e.file_name().to_string_lossy().parse().unwrap_or(-1);
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
        let (Some(a), Some(b)) = (stat.find('('), stat.rfind(')')) else {
            continue;
        };
        let name = &stat[a + 1..b];
        if tid != main_tid && !prefixes.iter().any(|p| name.starts_with(p)) {
            continue;
        }
        let f: Vec<&str> = stat[b + 2..].split(' ').collect();
        // fields after the name: state(0) ... utime(11) stime(12)
        total += f[11].parse::<u64>().unwrap_or(0) + f[12].parse::<u64>().unwrap_or(0);
    }
    total
}

struct RunResult {
    cpu_pct: f64,
    lat_us: Vec<f64>,
    sent: Vec<u64>,
    dropped: Vec<u64>,
}

fn viewer(
    url: String,
    stop: Arc<AtomicBool>,
    publish_at: Arc<Mutex<Vec<Option<Instant>>>>,
    base_ns: u64,
    period_ns: u64,
    lat: Arc<Mutex<Vec<f64>>>,
) {
    let addr = url.trim_start_matches("ws://").to_string();
    let stream = TcpStream::connect(&addr).expect("connect");
    let mut req =
        tungstenite::client::IntoClientRequest::into_client_request(url.as_str()).unwrap();
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.websocket.v1".parse().unwrap(),
    );
    let (mut ws, _) = tungstenite::client(req, stream).expect("handshake");
    let mut chans = Vec::new();
    while chans.is_empty() {
        if let Message::Text(t) = ws.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                chans = v["channels"].as_array().unwrap().clone();
            }
        }
    }
    let subs: Vec<serde_json::Value> = chans
        .iter()
        .map(|c| serde_json::json!({"id": c["id"], "channelId": c["id"]}))
        .collect();
    let nav_id = chans
        .iter()
        .find(|c| c["topic"] == "/nav.filter")
        .map(|c| c["id"].as_u64().unwrap())
        .unwrap() as u32;
    let sub = serde_json::json!({"op": "subscribe", "subscriptions": subs});
    ws.send(Message::Text(sub.to_string().into())).unwrap();
    ws.get_ref()
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut mine = Vec::new();
    while !stop.load(Ordering::Acquire) {
        match ws.read() {
            Ok(Message::Binary(b)) => {
                let now = Instant::now();
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
                if sub != nav_id {
                    continue;
                }
                let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
                let i = ((t - base_ns + period_ns / 2) / period_ns) as usize;
                if let Some(Some(p)) = publish_at.lock().unwrap().get(i) {
                    mine.push((now - *p).as_secs_f64() * 1e6);
                }
            }
            Ok(_) => {}
            Err(_) => {}
        }
    }
    lat.lock().unwrap().extend(mine);
}

fn run(viewers: usize, seconds: f64, rate_hz: f64) -> RunResult {
    let cfg = ServerConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        name: "bench".into(),
        queue: 1024,
    };
    let dir = std::env::temp_dir().join(format!("bench_foxglove_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::env::set_current_dir(&dir).unwrap();
    let mut st = FoxgloveServer::with_config("bench", cfg, &[("nav.filter".into(), MsgKind::Nav)]);
    st.on_tick(0.0, &mut NoOut).unwrap();
    let url = std::fs::read_to_string(dir.join("bench.endpoint"))
        .unwrap()
        .trim()
        .to_string();
    let n = (seconds * rate_hz) as usize;
    let period_ns = (1e9 / rate_hz) as u64;
    let t0_gps = 2345.0 * 604_800.0 + 356_400.0;
    let base_ns = railnav::io::mcap::gps_to_unix_ns(t0_gps).unwrap().0;
    let publish_at = Arc::new(Mutex::new(vec![None; n]));
    let lat = Arc::new(Mutex::new(Vec::new()));
    let stop = Arc::new(AtomicBool::new(false));
    let hs: Vec<_> = (0..viewers)
        .map(|_| {
            let (u, s, p, l) = (url.clone(), stop.clone(), publish_at.clone(), lat.clone());
            std::thread::Builder::new()
                .name("bench-viewer".into())
                .spawn(move || viewer(u, s, p, base_ns, period_ns, l))
                .unwrap()
        })
        .collect();
    // every viewer subscribed (the stage registers them on its tick)
    let t_sub = Instant::now();
    while st.viewers_subscribed() < viewers {
        assert!(
            t_sub.elapsed() < Duration::from_secs(20),
            "viewers did not subscribe"
        );
        st.on_tick(0.0, &mut NoOut).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    let main_tid = unsafe { libc::gettid() };
    let prefixes = ["foxglove-"];
    let ticks0 = thread_ticks(&prefixes, main_tid);
    let mut nav = NavState::default();
    nav.header.layout = LAYOUT_VERSION;
    nav.header.kind = MsgKind::Nav as u16;
    nav.lat_rad = 30.5f64.to_radians();
    nav.lon_rad = 114.3f64.to_radians();
    nav.q_nb = [1.0, 0.0, 0.0, 0.0];
    let start = Instant::now();
    let mut last_tick = start;
    for i in 0..n {
        let due = start + Duration::from_nanos(i as u64 * period_ns);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        nav.header.seq = i as u64;
        nav.header.t_s = t0_gps + i as f64 / rate_hz;
        nav.lat_rad += 1e-9;
        nav.dist_m = i as f64 * 0.01;
        publish_at.lock().unwrap()[i] = Some(Instant::now());
        st.on_message(0, MsgRef::Nav(&nav), &mut NoOut).unwrap();
        if last_tick.elapsed() >= Duration::from_millis(10) {
            st.on_tick(0.0, &mut NoOut).unwrap();
            last_tick = Instant::now();
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let ticks1 = thread_ticks(&prefixes, main_tid);
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    // let the viewers read what is in flight, then end
    std::thread::sleep(Duration::from_millis(300));
    st.on_end_of_stream(0, &mut NoOut).unwrap();
    stop.store(true, Ordering::Release);
    for h in hs {
        h.join().unwrap();
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("bench.viewers.json")).unwrap())
            .unwrap();
    let vs = v["viewers"].as_array().unwrap();
    let lat = lat.lock().unwrap().clone();
    RunResult {
        cpu_pct: (ticks1 - ticks0) as f64 / hz / wall * 100.0,
        lat_us: lat,
        sent: vs.iter().map(|x| x["sent"].as_u64().unwrap()).collect(),
        dropped: vs.iter().map(|x| x["dropped"].as_u64().unwrap()).collect(),
    }
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn median(mut v: Vec<f64>) -> f64 {
    quantile(&mut v, 0.5)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |k: &str, d: f64| {
        args.iter()
            .position(|a| a == k)
            .and_then(|i| args.get(i + 1))
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let seconds = arg("--seconds", 10.0);
    let reps = arg("--reps", 3.0) as usize;
    let rate = arg("--rate", 200.0);
    println!("foxglove_server, nav.filter at {rate} Hz, {seconds} s per run, {reps} reps");
    println!(
        "{:>7} {:>4} {:>9} {:>9} {:>9} {:>9} {:>12} {:>10}",
        "viewers", "rep", "cpu_%", "p50_us", "p99_us", "max_us", "sent/viewer", "dropped"
    );
    let mut cpu = [Vec::new(), Vec::new()];
    let mut p50 = [Vec::new(), Vec::new()];
    let mut p99 = [Vec::new(), Vec::new()];
    for rep in 0..reps {
        for (k, viewers) in [1usize, 3].into_iter().enumerate() {
            let mut r = run(viewers, seconds, rate);
            let (a, b, c) = (
                quantile(&mut r.lat_us, 0.5),
                quantile(&mut r.lat_us, 0.99),
                quantile(&mut r.lat_us, 1.0),
            );
            println!(
                "{:>7} {:>4} {:>9.2} {:>9.0} {:>9.0} {:>9.0} {:>12} {:>10}",
                viewers,
                rep,
                r.cpu_pct,
                a,
                b,
                c,
                r.sent.iter().min().copied().unwrap_or(0),
                r.dropped.iter().sum::<u64>()
            );
            cpu[k].push(r.cpu_pct);
            p50[k].push(a);
            p99[k].push(b);
        }
    }
    for (k, viewers) in [1, 3].into_iter().enumerate() {
        println!(
            "median {viewers} viewer(s): cpu {:.2} % (worst {:.2}), latency p50 {:.0} µs, p99 {:.0} µs (worst p99 {:.0})",
            median(cpu[k].clone()),
            cpu[k].iter().cloned().fold(0.0, f64::max),
            median(p50[k].clone()),
            median(p99[k].clone()),
            p99[k].iter().cloned().fold(0.0, f64::max),
        );
    }
    println!(
        "ratio cpu 3 viewers / 1 viewer (medians): {:.2}",
        median(cpu[1].clone()) / median(cpu[0].clone())
    );
}
