//! Self-check with railnav's own mechanization (src/nav/mech.rs, KF-GINS
//! NED algorithm): error-free simulated increments integrated from the true
//! initial state drift < 1 mm in 60 s.

use railnav::nav::mech::{mechanize, ImuInc};
use railnav::nav::state::Pva;
use railnav::nav::{earth, rotation};
use railnav::sim::engine::{SimOptions, Simulator};
use railnav::sim::scenario::scenario;

fn run(name: &str, skip_s: f64, seconds: f64) -> (f64, f64) {
    let sc = scenario(name).unwrap();
    let mut sim = Simulator::new(
        &sc,
        SimOptions {
            seed: 7,
            perfect: true,
        },
    )
    .unwrap();
    let n_skip = (skip_s * sc.imu_rate_hz).round() as u64;
    let mut e0 = sim.next_epoch().unwrap();
    for _ in 0..n_skip {
        e0 = sim.next_epoch().unwrap();
    }
    let t = &e0.truth;
    let mut pva = Pva {
        t_s: e0.t_sow_s,
        blh: t.blh,
        vel_n: t.vel_ned_mps,
        q_bn: nalgebra::UnitQuaternion::from_matrix(&t.c_bn),
    };
    let mut prev = ImuInc {
        t_s: e0.t_sow_s,
        dt_s: sim.dt_s,
        dtheta: e0.dtheta_rad,
        dvel: e0.dvel_mps,
    };
    let n = (seconds * sc.imu_rate_hz).round() as u64;
    let (mut ep, mut ea) = (0.0f64, 0.0f64);
    for _ in 0..n {
        let e = sim.next_epoch().unwrap();
        let cur = ImuInc {
            t_s: e.t_sow_s,
            dt_s: sim.dt_s,
            dtheta: e.dtheta_rad,
            dvel: e.dvel_mps,
        };
        pva = mechanize(&pva, &prev, &cur);
        prev = cur;
        let d = earth::ned_offset_m(&e.truth.blh, &pva.blh);
        ep = ep.max(d.norm());
        let dq = pva.q_bn * nalgebra::UnitQuaternion::from_matrix(&e.truth.c_bn).inverse();
        ea = ea.max(rotation::quat_to_rotvec(&dq).norm());
    }
    (ep, ea)
}

#[test]
fn nav_mech_selfcheck_below_1mm_in_60s() {
    for (name, skip) in [("smoke", 0.0), ("sample", 20.0)] {
        let (ep, ea) = run(name, skip, 60.0);
        eprintln!("nav::mech self-check {name} 60 s from t={skip} s: max pos err {:.4} mm, att err {:.3e} rad", ep * 1e3, ea);
        assert!(ep < 1e-3, "{name}: {ep} m");
        assert!(ea < 1e-8, "{name}: {ea} rad");
    }
}
