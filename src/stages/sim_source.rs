//! `sim_source`: the trolley simulator as a live source stage. Publishes
//! `ImuSample` (every IMU epoch), `GnssFix` (RTK at its rate) and `OdoSample`
//! (odometer at its rate) in time order, paced (`rate = "1x"`, `"10x"`; `1x`
//! by default in a live pipeline) or as fast as possible (`rate = "max"`,
//! `batch` epochs per wake).
//!
//! Settings: declared in `SETTINGS`, listed by `railnav stages sim_source`
//! (a scenario file is relative to the pipeline file).
//!
//! Times: t_s = GPS week · 604800 + seconds of week (continuous GPS seconds).
//! An IMU sample at t holds the increments over (t − dt, t]; the first sample
//! has dt_s = 0 as the message contract says (its increments still cover one
//! interval; consumers start integrating at the second sample). On equal
//! times the GNSS fix is published before the IMU sample of that epoch.

use crate::io::pace::Pacer;
use crate::msg::*;
use crate::sim::engine::{Epoch, SimOptions, Simulator};
use crate::stages::api::{
    rate, DefaultIs, Output, PortSpec, Role, Setting, SettingError, Stage, StageContext, StageSpec,
    Ty, RATE_SETTING,
};

pub const OUT_IMU: usize = 0;
pub const OUT_GNSS: usize = 1;
pub const OUT_ODO: usize = 2;

pub const SPEC: StageSpec = StageSpec {
    kind: "sim_source",
    description:
        "simulated trolley survey (exact IMU, RTK GNSS, odometer) from railnav sim scenarios",
    inputs: &[],
    outputs: &[
        PortSpec::required("imu", MsgKind::Imu),
        PortSpec::optional("gnss", MsgKind::Gnss),
        PortSpec::optional("odo", MsgKind::Odo),
    ],
    settings: SETTINGS,
    role: Role::Source,
};

use crate::msg::GPS_WEEK_S as WEEK_S;
const SETTINGS: &[Setting] = &[
    Setting::new(
        "scenario",
        Ty::Str,
        DefaultIs::Str("smoke"),
        "",
        "a built-in scenario (`railnav sim --list`) or a .json/.toml file",
    ),
    Setting::new(
        "seed",
        Ty::Count,
        DefaultIs::Count(1),
        "",
        "random seed of the sensor errors",
    ),
    Setting::new(
        "perfect",
        Ty::Bool,
        DefaultIs::Bool(false),
        "",
        "error-free sensors",
    ),
    Setting::new(
        "imu",
        Ty::Str,
        DefaultIs::Derived("the scenario's"),
        "",
        "IMU profile: navigation, tactical, mems or a TOML path",
    ),
    Setting::new(
        "body_motion",
        Ty::Bool,
        DefaultIs::Derived("the scenario's"),
        "",
        "simulate the trolley body's motion",
    ),
    Setting::new(
        "irregularities",
        Ty::Bool,
        DefaultIs::Derived("the scenario's"),
        "",
        "simulate track irregularities",
    ),
    RATE_SETTING,
    Setting::new(
        "batch",
        Ty::Count,
        DefaultIs::Count(2000),
        "epochs",
        "epochs per wake when not paced (at least 1)",
    ),
    Setting::new(
        "duration_s",
        Ty::Number,
        DefaultIs::Unset("the whole scenario"),
        "s",
        "stop after this much simulated time (> 0)",
    ),
];

fn bad(key: &str, msg: impl std::fmt::Display) -> anyhow::Error {
    SettingError::new(key, msg.to_string()).into()
}

pub struct SimSource {
    sim: Simulator,
    week_s: f64,
    pacer: Pacer,
    batch: usize,
    end_k: u64,
    pending: Option<Epoch>,
    done: bool,
    publish_gnss: bool,
    publish_odo: bool,
    n_imu: u64,
    n_gnss: u64,
    n_odo: u64,
}

impl SimSource {
    /// Build from pipeline-file settings (the registry's constructor).
    pub fn new(settings: &toml::Table, ctx: &StageContext) -> anyhow::Result<Self> {
        let c = |i: usize| ctx.outputs_connected.get(i).copied().unwrap_or(false);
        // a scenario file path is relative to the pipeline file
        let mut st = settings.clone();
        if let Some(toml::Value::String(p)) = SPEC.read(settings)?.value("scenario") {
            let path = std::path::Path::new(p);
            let is_file = p.ends_with(".json") || p.ends_with(".toml");
            if is_file && path.is_relative() {
                let full = ctx.base_dir.join(path);
                st.insert(
                    "scenario".into(),
                    toml::Value::String(full.to_string_lossy().into_owned()),
                );
            }
        }
        Self::with_ports(&st, [c(OUT_IMU), c(OUT_GNSS), c(OUT_ODO)], ctx.live)
    }

    /// Build from settings, which outputs are connected, and whether run live.
    pub fn with_ports(
        settings: &toml::Table,
        outputs_connected: [bool; 3],
        live: bool,
    ) -> anyhow::Result<Self> {
        let st = SPEC.read(settings)?;
        let name = st.str_or_default("scenario")?;
        let mut sc = crate::sim::scenario::load(name).map_err(|e| bad("scenario", e))?;
        if let Some(p) = st.str("imu")? {
            sc.imu_profile = p.to_string();
        }
        if let Some(b) = st.opt_bool("body_motion")? {
            sc.body.enabled = b;
        }
        if let Some(b) = st.opt_bool("irregularities")? {
            sc.track.irregularity.enabled = b;
        }
        let publish_odo = outputs_connected[OUT_ODO];
        sc.odo.enabled = publish_odo;
        let opts = SimOptions {
            seed: st.u64("seed")?,
            perfect: st.bool("perfect")?,
        };
        let pacer = Pacer::new(rate(&st, live)?);
        let sim = Simulator::new(&sc, opts).map_err(|e| bad("scenario", format!("{e:#}")))?;
        let end_k = match st.opt_f64("duration_s")? {
            Some(d) if d > 0.0 => ((d / sim.dt_s).floor() as u64 + 1).min(sim.n_epochs),
            Some(_) => return Err(bad("duration_s", "expected a duration > 0 s")),
            None => sim.n_epochs,
        };
        Ok(Self {
            week_s: sim.scenario.gps_week as f64 * WEEK_S,
            sim,
            pacer,
            batch: st.u64("batch")?.max(1) as usize,
            end_k,
            pending: None,
            done: false,
            publish_gnss: outputs_connected[OUT_GNSS],
            publish_odo,
            n_imu: 0,
            n_gnss: 0,
            n_odo: 0,
        })
    }

    /// The simulator (scenario, truth access).
    pub fn simulator(&self) -> &Simulator {
        &self.sim
    }

    fn publish(&mut self, e: &Epoch, out: &mut dyn Output) {
        let t = self.week_s + e.t_sow_s;
        let header = Header {
            t_s: t,
            ..Default::default()
        };
        if let (true, Some(g)) = (self.publish_gnss, &e.gnss) {
            let v = self.sim.scenario.gnss.vel_std_mps;
            let fix = GnssFix {
                header,
                lat_rad: g.blh[0],
                lon_rad: g.blh[1],
                h_m: g.blh[2],
                pos_std_ned_m: [g.std_ned_m[0], g.std_ned_m[1], g.std_ned_m[2]],
                vel_ned_mps: [g.vel_ned_mps[0], g.vel_ned_mps[1], g.vel_ned_mps[2]],
                vel_std_ned_mps: [v, v, v],
                has_vel: 1,
                quality: gnss_quality::RTK_FIXED,
                n_sats: 18,
                _pad: [0; 5],
            };
            out.publish(OUT_GNSS, MsgRef::Gnss(&fix));
            self.n_gnss += 1;
        }
        let imu = ImuSample {
            header,
            dtheta_rad: [e.dtheta_rad[0], e.dtheta_rad[1], e.dtheta_rad[2]],
            dvel_mps: [e.dvel_mps[0], e.dvel_mps[1], e.dvel_mps[2]],
            dt_s: if e.k == 0 { 0.0 } else { self.sim.dt_s },
            status: 0,
            _pad: 0,
        };
        out.publish(OUT_IMU, MsgRef::Imu(&imu));
        self.n_imu += 1;
        if let (true, Some(o)) = (self.publish_odo, &e.odo) {
            let odo = OdoSample {
                header,
                ddist_m: o.ddist_m,
                dt_s: o.dt_s,
                speed_mps: o.ddist_m / o.dt_s,
                status: 0,
                _pad: 0,
            };
            out.publish(OUT_ODO, MsgRef::Odo(&odo));
            self.n_odo += 1;
        }
    }
}

impl Stage for SimSource {
    fn on_tick(&mut self, now_s: f64, out: &mut dyn Output) -> anyhow::Result<()> {
        if self.done {
            return Ok(());
        }
        // paced: everything due by now (bounded by 10 s of data per wake);
        // unpaced: `batch` epochs per wake
        let limit = if self.pacer.paced() {
            (10.0 / self.sim.dt_s) as usize
        } else {
            self.batch
        };
        for _ in 0..limit {
            let e = match self.pending.take() {
                Some(e) => e,
                None => {
                    if self.n_imu >= self.end_k {
                        self.done = true;
                        return Ok(());
                    }
                    match self.sim.next_epoch() {
                        Some(e) => e,
                        None => {
                            self.done = true;
                            return Ok(());
                        }
                    }
                }
            };
            if !self.pacer.due(now_s, e.t_rel_s) {
                self.pending = Some(e);
                return Ok(());
            }
            self.publish(&e, out);
        }
        Ok(())
    }
    fn finished(&self) -> bool {
        self.done
    }
    fn summary(&self) -> String {
        format!(
            "sim {} seed {}: imu {} gnss {} ({} dropped in outages) odo {}",
            self.sim.scenario.name,
            self.sim.options.seed,
            self.n_imu,
            self.n_gnss,
            self.sim.gnss_errors.n_outage_dropped,
            self.n_odo
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default)]
    struct Collect {
        imu: Vec<ImuSample>,
        gnss: Vec<GnssFix>,
        odo: Vec<OdoSample>,
        order: Vec<(MsgKind, f64)>,
    }
    impl Output for Collect {
        fn publish(&mut self, port: usize, msg: MsgRef<'_>) {
            self.order.push((msg.kind(), msg.header().t_s));
            match (port, msg) {
                (OUT_IMU, MsgRef::Imu(m)) => self.imu.push(*m),
                (OUT_GNSS, MsgRef::Gnss(m)) => self.gnss.push(*m),
                (OUT_ODO, MsgRef::Odo(m)) => self.odo.push(*m),
                _ => panic!("wrong port {port} for {:?}", msg.kind()),
            }
        }
    }

    fn new(st: &toml::Table) -> anyhow::Result<SimSource> {
        SimSource::with_ports(st, [true, true, true], false)
    }

    fn table(s: &str) -> toml::Table {
        toml::from_str(s).unwrap()
    }

    #[test]
    fn as_fast_as_possible_matches_the_file_generator() {
        let st = table("scenario = \"smoke\"\nseed = 3\nduration_s = 12.0\nbatch = 500");
        let mut src = new(&st).unwrap();
        let mut out = Collect::default();
        let mut ticks = 0;
        while !src.finished() {
            src.on_tick(0.0, &mut out).unwrap();
            ticks += 1;
        }
        assert_eq!(out.imu.len(), 2401);
        assert!(ticks >= 5);
        assert_eq!(out.gnss.len(), 13);
        assert_eq!(out.odo.len(), 12 * 50);
        // identical to the offline generator
        let sc = crate::sim::scenario::scenario("smoke").unwrap();
        let mut sim = Simulator::new(
            &sc,
            SimOptions {
                seed: 3,
                perfect: false,
            },
        )
        .unwrap();
        for m in &out.imu {
            let e = sim.next_epoch().unwrap();
            assert_eq!(
                m.dtheta_rad,
                [e.dtheta_rad[0], e.dtheta_rad[1], e.dtheta_rad[2]]
            );
            assert_eq!(m.dvel_mps, [e.dvel_mps[0], e.dvel_mps[1], e.dvel_mps[2]]);
            assert_eq!(m.header.t_s, 2345.0 * WEEK_S + e.t_sow_s);
        }
        assert_eq!(out.imu[0].dt_s, 0.0);
        assert!((out.imu[1].dt_s - 0.005).abs() < 1e-15);
        // time order, GNSS first on equal times
        for w in out.order.windows(2) {
            assert!(w[1].1 >= w[0].1);
            if w[1].1 == w[0].1 && w[1].0 == MsgKind::Gnss {
                assert_ne!(w[0].0, MsgKind::Imu, "GNSS after IMU at the same time");
            }
        }
    }

    #[test]
    fn paced_to_real_time() {
        let st = table("scenario = \"smoke\"\nrate = \"2x\"");
        let mut src = new(&st).unwrap();
        let mut out = Collect::default();
        src.on_tick(100.0, &mut out).unwrap();
        assert_eq!(out.imu.len(), 1);
        src.on_tick(100.5, &mut out).unwrap();
        // 0.5 s of wall clock at speed 2 = 1 s of data = 200 more epochs
        assert_eq!(out.imu.len(), 201);
        assert!(!src.finished());
    }

    #[test]
    fn bad_settings_name_the_key() {
        let e = new(&table("scenari = \"x\"")).err().unwrap();
        assert!(format!("{e}").contains("scenari"));
        let e = new(&table("scenario = \"nope\"")).err().unwrap();
        assert!(format!("{e}").contains("scenario"));
        let e = new(&table("seed = -1")).err().unwrap();
        assert!(format!("{e}").contains("seed"));
        let e = new(&table("rate = \"0x\"")).err().unwrap();
        assert!(format!("{e}").contains("rate"));
    }
}
