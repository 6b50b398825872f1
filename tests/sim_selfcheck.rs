//! Self-check of the simulator: error-free increments integrated from the true
//! initial state by an independent strapdown (ECEF, two-sample coning and
//! sculling, predictor–corrector gravity/Coriolis) must follow the truth to
//! well below a millimetre over 60 s.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use railnav::nav::{earth, rotation};
use railnav::sim::engine::{SimOptions, Simulator};
use railnav::sim::scenario::scenario;

/// Reference strapdown in ECEF (test-only, independent of src/nav/mech.rs).
struct EcefMech {
    r: Vector3<f64>,
    v: Vector3<f64>,
    q_be: UnitQuaternion<f64>,
    prev_dth: Vector3<f64>,
    prev_dv: Vector3<f64>,
}

fn gravity_e(r: &Vector3<f64>) -> Vector3<f64> {
    let blh = earth::ecef_to_blh(r);
    earth::cne(blh[0], blh[1]) * earth::gravity_n(blh[0], blh[2])
}

impl EcefMech {
    fn step(&mut self, dth: &Vector3<f64>, dv: &Vector3<f64>, dt: f64) {
        let wie = Vector3::new(0.0, 0.0, earth::WGS84_WIE_RADPS);
        let c_prev = self.q_be.to_rotation_matrix().into_inner();
        // velocity: sculling + rotation compensation, e-frame rotation over the step
        let dv_b =
            dv + 0.5 * dth.cross(dv) + (self.prev_dth.cross(dv) + self.prev_dv.cross(dth)) / 12.0;
        let dv_sf = c_prev * dv_b - 0.5 * dt * wie.cross(&(c_prev * dv));
        // predictor–corrector for gravity and Coriolis
        let g0 = gravity_e(&self.r) - 2.0 * wie.cross(&self.v);
        let mut v1 = self.v + dv_sf + g0 * dt;
        let mut r1 = self.r + 0.5 * (self.v + v1) * dt;
        for _ in 0..2 {
            let g1 = gravity_e(&r1) - 2.0 * wie.cross(&v1);
            v1 = self.v + dv_sf + 0.5 * (g0 + g1) * dt;
            r1 = self.r + 0.5 * (self.v + v1) * dt;
        }
        // attitude: coning-corrected rotation vector, Earth rotation
        let phi = dth + self.prev_dth.cross(dth) / 12.0;
        let q_b = rotation::rotvec_to_quat(&phi);
        let q_e = UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(
            &Vector3::z_axis(),
            -earth::WGS84_WIE_RADPS * dt,
        ));
        self.q_be = q_e * self.q_be * q_b;
        self.r = r1;
        self.v = v1;
        self.prev_dth = *dth;
        self.prev_dv = *dv;
    }
}

/// Run the self-check on a scenario for `seconds`; returns (max position
/// error m, max velocity error m/s, max attitude error rad).
fn self_check(name: &str, seconds: f64, skip_s: f64) -> (f64, f64, f64) {
    let mut sc = scenario(name).unwrap();
    // start the check while moving (skip the initial rest) by cutting nothing:
    // the initial state is taken at the first epoch after `skip_s`.
    sc.odo.enabled = false;
    let mut sim = Simulator::new(
        &sc,
        SimOptions {
            seed: 7,
            perfect: true,
        },
    )
    .unwrap();
    let n_skip = (skip_s * sc.imu_rate_hz).round() as u64;
    let mut first = None;
    for _ in 0..=n_skip {
        first = sim.next_epoch();
    }
    let e0 = first.unwrap();
    let mut m = EcefMech {
        r: e0.kin.r_e,
        v: e0.kin.v_e,
        q_be: UnitQuaternion::from_matrix(&e0.kin.c_be),
        prev_dth: e0.dtheta_rad,
        prev_dv: e0.dvel_mps,
    };
    let dt = sim.dt_s;
    let n = (seconds * sc.imu_rate_hz).round() as u64;
    let (mut ep, mut ev, mut ea) = (0.0f64, 0.0f64, 0.0f64);
    for _ in 0..n {
        let e = sim.next_epoch().unwrap();
        m.step(&e.dtheta_rad, &e.dvel_mps, dt);
        ep = ep.max((m.r - e.kin.r_e).norm());
        ev = ev.max((m.v - e.kin.v_e).norm());
        let dc: Matrix3<f64> = m.q_be.to_rotation_matrix().into_inner() * e.kin.c_be.transpose();
        let ang = rotation::quat_to_rotvec(&UnitQuaternion::from_matrix(&dc)).norm();
        ea = ea.max(ang);
    }
    (ep, ev, ea)
}

#[test]
fn selfcheck_smoke_drift_below_1mm_in_60s() {
    let (ep, ev, ea) = self_check("smoke", 60.0, 0.0);
    eprintln!(
        "self-check smoke 60 s: max pos err {:.4} mm, vel err {:.4} mm/s, att err {:.3e} rad",
        ep * 1e3,
        ev * 1e3,
        ea
    );
    assert!(ep < 1e-3, "position drift {ep} m");
    assert!(ea < 1e-8, "attitude drift {ea} rad");
}

#[test]
fn selfcheck_sample_curve_cant_vertical_curve_while_moving() {
    // start at 20 s (cruising in the curve), 60 s of motion through the transitions
    let (ep, ev, ea) = self_check("sample", 60.0, 20.0);
    eprintln!(
        "self-check sample 60 s from t=20 s: max pos err {:.4} mm, vel err {:.4} mm/s, att err {:.3e} rad",
        ep * 1e3,
        ev * 1e3,
        ea
    );
    assert!(ep < 1e-3, "position drift {ep} m");
    assert!(ea < 1e-8, "attitude drift {ea} rad");
}
