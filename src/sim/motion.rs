//! Speed profile: chainage s(t) as a smooth (C²) function of time.
//!
//! A survey is a sequence of rests and moves. A move from s_a to s_b at
//! cruise speed V with ramp time T_a: acceleration a(τ) = (V/T_a)(1 − cos 2πτ/T_a)
//! (zero acceleration and zero jerk at both ends of the ramp), cruise with a
//! push modulation v_m(τ) = δ (cos 2πτ/T_m − cos 4πτ/T_m) over an integer number of
//! periods (zero mean, zero speed and acceleration change at the ends), and the
//! mirrored deceleration. On the return pass s decreases: the trolley is pulled
//! back without turning, so it moves backwards in its own frame.

use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// One move: optional rest before it, then travel to `to_chainage_m`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Leg {
    pub rest_before_s: f64,
    pub to_chainage_m: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MotionSpec {
    pub start_chainage_m: f64,
    pub cruise_speed_mps: f64,
    pub ramp_time_s: f64,
    /// Relative amplitude of the push modulation (0 = constant cruise speed).
    pub push_modulation: f64,
    /// Nominal push period, s.
    pub push_period_s: f64,
    pub legs: Vec<Leg>,
    pub rest_after_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Rest {
        t0: f64,
        s: f64,
    },
    /// Ramp up (dir = ±1) from s0 at t0.
    Accel {
        t0: f64,
        s0: f64,
        dir: f64,
    },
    Cruise {
        t0: f64,
        s0: f64,
        dir: f64,
        tm: f64,
    },
    /// Ramp down ending at s1 at t1.
    Decel {
        t1: f64,
        s1: f64,
        dir: f64,
    },
}

#[derive(Debug, Clone)]
pub struct Motion {
    pub spec: MotionSpec,
    /// Phase start times (sorted) and phases.
    starts: Vec<f64>,
    phases: Vec<Phase>,
    pub duration_s: f64,
    /// Time breakpoints where s''' may jump.
    pub breakpoints_s: Vec<f64>,
    /// Chainage range covered.
    pub s_min_m: f64,
    pub s_max_m: f64,
}

/// Sample of the motion at t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionSample {
    pub s: f64,
    pub sdot: f64,
    pub sddot: f64,
}

impl Motion {
    pub fn new(spec: &MotionSpec) -> anyhow::Result<Self> {
        let v = spec.cruise_speed_mps;
        let ta = spec.ramp_time_s;
        anyhow::ensure!(
            v > 0.0 && v <= 20.0 && ta >= 0.1,
            "motion: cruise_speed_mps must be in (0, 20] and ramp_time_s >= 0.1 s, got {v} and {ta}"
        );
        anyhow::ensure!(
            spec.push_period_s >= 0.5 && (0.0..0.5).contains(&spec.push_modulation),
            "motion: push_period_s must be >= 0.5 s and push_modulation in [0, 0.5)"
        );
        let mut starts = Vec::new();
        let mut phases = Vec::new();
        let mut t = 0.0;
        let mut s = spec.start_chainage_m;
        let (mut smin, mut smax) = (s, s);
        for (i, leg) in spec.legs.iter().enumerate() {
            anyhow::ensure!(
                leg.rest_before_s == 0.0 || leg.rest_before_s >= 0.1,
                "motion: leg {i}: rest_before_s must be 0 or >= 0.1 s, got {}",
                leg.rest_before_s
            );
            if leg.rest_before_s > 0.0 || i == 0 {
                starts.push(t);
                phases.push(Phase::Rest { t0: t, s });
                t += leg.rest_before_s;
            }
            let dist = (leg.to_chainage_m - s).abs();
            let dir = (leg.to_chainage_m - s).signum();
            anyhow::ensure!(
                dist >= v * ta,
                "motion: leg {i}: distance {dist:.3} m shorter than V·T_a = {:.3} m",
                v * ta
            );
            let tc = dist / v - ta;
            starts.push(t);
            phases.push(Phase::Accel { t0: t, s0: s, dir });
            t += ta;
            let s_c = s + dir * v * ta / 2.0;
            if tc > 0.0 {
                let n = (tc / spec.push_period_s.max(1e-3)).round().max(1.0);
                starts.push(t);
                phases.push(Phase::Cruise {
                    t0: t,
                    s0: s_c,
                    dir,
                    tm: tc / n,
                });
                t += tc;
            }
            starts.push(t);
            t += ta;
            phases.push(Phase::Decel {
                t1: t,
                s1: leg.to_chainage_m,
                dir,
            });
            s = leg.to_chainage_m;
            smin = smin.min(s);
            smax = smax.max(s);
        }
        starts.push(t);
        phases.push(Phase::Rest { t0: t, s });
        let duration = t + spec.rest_after_s;
        let breakpoints_s = starts.clone();
        Ok(Self {
            spec: spec.clone(),
            starts,
            phases,
            duration_s: duration,
            breakpoints_s,
            s_min_m: smin,
            s_max_m: smax,
        })
    }

    /// Ramp: distance, speed, acceleration at τ ∈ [0, T_a] from rest.
    #[inline]
    fn ramp(&self, tau: f64) -> (f64, f64, f64) {
        let v = self.spec.cruise_speed_mps;
        let ta = self.spec.ramp_time_s;
        let w = TAU / ta;
        let (sn, cs) = (w * tau).sin_cos();
        (
            v * (tau * tau / (2.0 * ta) + (cs - 1.0) / (w * w * ta)),
            v * (tau / ta - sn / TAU),
            v / ta * (1.0 - cs),
        )
    }

    pub fn at(&self, t: f64) -> MotionSample {
        let i = self.starts.partition_point(|&x| x <= t).saturating_sub(1);
        match self.phases[i] {
            Phase::Rest { s, .. } => MotionSample {
                s,
                sdot: 0.0,
                sddot: 0.0,
            },
            Phase::Accel { t0, s0, dir } => {
                let (d, v, a) = self.ramp(t - t0);
                MotionSample {
                    s: s0 + dir * d,
                    sdot: dir * v,
                    sddot: dir * a,
                }
            }
            Phase::Cruise { t0, s0, dir, tm } => {
                let v = self.spec.cruise_speed_mps;
                let dl = self.spec.push_modulation * v;
                let tau = t - t0;
                let w = TAU / tm;
                let (s1, c1) = (w * tau).sin_cos();
                let (s2, c2) = (2.0 * w * tau).sin_cos();
                // v_m = δ(cos wτ − cos 2wτ); ∫ = δ(sin wτ / w − sin 2wτ / 2w)
                let dist = v * tau + dl * (s1 / w - s2 / (2.0 * w));
                let vel = v + dl * (c1 - c2);
                let acc = dl * (-w * s1 + 2.0 * w * s2);
                MotionSample {
                    s: s0 + dir * dist,
                    sdot: dir * vel,
                    sddot: dir * acc,
                }
            }
            Phase::Decel { t1, s1, dir } => {
                let (d, v, a) = self.ramp(t1 - t);
                MotionSample {
                    s: s1 - dir * d,
                    sdot: dir * v,
                    sddot: -dir * a,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> MotionSpec {
        MotionSpec {
            start_chainage_m: 100.0,
            cruise_speed_mps: 3.0,
            ramp_time_s: 5.0,
            push_modulation: 0.06,
            push_period_s: 2.5,
            legs: vec![
                Leg {
                    rest_before_s: 5.0,
                    to_chainage_m: 250.0,
                },
                Leg {
                    rest_before_s: 4.0,
                    to_chainage_m: 120.0,
                },
            ],
            rest_after_s: 3.0,
        }
    }

    #[test]
    fn continuity_and_end_points() {
        let m = Motion::new(&spec()).unwrap();
        // duration: 5 + (5 + 150/3) + 4 + (5 + 130/3) + 3
        let exp = 5.0 + 55.0 + 4.0 + 5.0 + 130.0 / 3.0 + 3.0;
        assert!((m.duration_s - exp).abs() < 1e-9);
        for &tb in &m.breakpoints_s {
            let a = m.at(tb - 1e-9);
            let b = m.at(tb + 1e-9);
            assert!((a.s - b.s).abs() < 1e-7, "s jump at {tb}");
            assert!((a.sdot - b.sdot).abs() < 1e-7, "v jump at {tb}");
            assert!(
                (a.sddot - b.sddot).abs() < 1e-6,
                "a jump at {tb}: {a:?} {b:?}"
            );
        }
        assert!((m.at(60.0).s - 250.0).abs() < 1e-9);
        assert_eq!(m.at(1e6).s, 120.0);
        assert_eq!(m.at(-5.0).s, 100.0);
        assert!(m.at(40.0).sdot > 2.5);
        assert!(m.at(90.0).sdot < -2.5);
    }

    #[test]
    fn derivatives_are_consistent() {
        // test-only: central differences of the closed forms
        let m = Motion::new(&spec()).unwrap();
        for t in [7.3, 20.1, 58.0, 80.0, 110.5] {
            let h = 1e-5;
            let (a, b, c) = (m.at(t - h), m.at(t), m.at(t + h));
            assert!(((c.s - a.s) / (2.0 * h) - b.sdot).abs() < 1e-6);
            assert!(((c.sdot - a.sdot) / (2.0 * h) - b.sddot).abs() < 1e-5);
        }
    }
}
