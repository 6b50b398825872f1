//! One pass of the monitor over the smoothed samples: the travelled
//! distance, the grid points, the windows and the irregularity (ΔV) runs.

use super::*;

impl MonitorStage {
    /// Travelled distance of the newest grid point.
    pub(super) fn chain_last_grid_m(&self) -> f64 {
        self.next_grid_m - self.s.grid_m
    }

    pub(super) fn with_reference(&self) -> bool {
        !matches!(self.reference, Reference::None)
    }

    pub(super) fn clear_pass(&mut self, out: &mut dyn Output) {
        self.finish_pass(out);
        self.pass_pushed = 0;
        self.next_eval_abs = 0;
        for b in self.err.iter_mut().chain(self.std.iter_mut()) {
            b.clear();
        }
        self.ne.clear();
        self.up.clear();
        self.chain.clear();
        self.t_grid.clear();
        self.pred.clear();
        self.pred_acc = NO_TERMS;
        self.prev = None;
        self.last_report_m = f64::NEG_INFINITY;
    }

    pub(super) fn on_smoothed(&mut self, m: &SmoothedState, out: &mut dyn Output) {
        let nav = &m.nav;
        self.samples += 1;
        self.take_terms(m);
        if nav.header.flags & flags::INVALID != 0 {
            self.invalid += 1;
            return;
        }
        let blh = [nav.lat_rad, nav.lon_rad, nav.h_m];
        let origin = *self.origin.get_or_insert(blh);
        let v = nav.vel_ned_mps;
        let sp = speed_mps(&v);
        if sp < self.s.min_speed_mps {
            self.stopped += 1;
            return;
        }
        if !(sp <= MAX_PLAUSIBLE_SPEED_MPS) {
            // a diverged solution: no grid points from it (each would be a
            // report), and the window it would break starts again
            self.implausible += 1;
            if self.prev.is_some() {
                self.clear_pass(out);
            }
            return;
        }
        let psi = travel_heading_rad(&v);
        self.follow_direction(psi, out);
        let t = nav.header.t_s;
        let d = ned_offset_m(&Vector3::from(origin), &Vector3::from(blh));
        let p = [d[0], d[1], d[2]];
        let contact = contact_point_ned(&p, &nav.att_rpy_rad, &self.s.lever_arm_m);
        let (err, chain_ref) = self.reference_error(t, &p, &contact, psi);
        let std = track_frame_std(psi, &nav.pos_std_ned_m);
        let mut dist = match self.prev {
            None => self.dist_m,
            Some((tp, dp, _)) => dp + 0.5 * (sp + self.prev_speed) * (t - tp).max(0.0),
        };
        if let Some((_, dp, _)) = self.prev {
            if dist - dp > MAX_STEP_M {
                // a gap in the data: the windows do not bridge it
                self.implausible += 1;
                self.clear_pass(out);
                dist = self.dist_m;
            }
        }
        let vals = GridVals {
            err,
            std,
            contact,
            chain: if chain_ref.is_finite() {
                chain_ref
            } else {
                dist
            },
        };
        self.advance_grid(t, dist, &vals, out);
        self.dist_m = dist;
        self.prev = Some((t, dist, vals));
        self.prev_speed = sp;
    }

    /// The smoother's fields and predicted terms of a sample (added to the
    /// next grid point).
    fn take_terms(&mut self, m: &SmoothedState) {
        self.smoother = (
            m.smoother_kind,
            m.smoother_lag_s,
            m.smoother_blend_s,
            m.pred_scale_m,
        );
        if m.pred_pairs == 0 && m.pred_cluster_pairs == 0 {
            return;
        }
        let t = m.nav.header.t_s;
        let a = &mut self.pred_acc;
        a.0 += PredTerms {
            sigma1_sum_m2: m.pred_sigma1_sum_m2,
            adev_sum_m2: m.pred_adev_sum_m2,
            pairs: m.pred_pairs,
            cluster_pairs: m.pred_cluster_pairs,
        };
        if a.1.is_nan() {
            a.1 = t;
        }
        a.2 = t;
    }

    /// A reversal of the direction of travel (heading `psi` against the
    /// first heading) ends the pass.
    fn follow_direction(&mut self, psi: f64, out: &mut dyn Output) {
        let p0 = *self.psi0.get_or_insert(psi);
        let dir: i8 = if (psi - p0).cos() >= 0.0 { 1 } else { -1 };
        if dir != self.dir {
            if self.dir != 0 {
                self.clear_pass(out);
            }
            self.dir = dir;
        }
    }

    /// The error of the sample (position `p`, contact point `contact`, NED
    /// from the origin) against the reference in the track frame, and the
    /// reference's chainage (NaN unless the reference is sleeper points).
    fn reference_error(
        &mut self,
        t: f64,
        p: &[f64; 3],
        contact: &[f64; 3],
        psi: f64,
    ) -> ([f64; 3], f64) {
        let mut chain_ref = f64::NAN;
        let err = match &mut self.reference {
            Reference::None => [f64::NAN; 3],
            Reference::Nav { t_s, ned, cursor } => match interp_at(t_s, ned, t, cursor) {
                Some(r) => ned_to_track(&[p[0] - r[0], p[1] - r[1], p[2] - r[2]], psi),
                None => {
                    self.reference_misses += 1;
                    [f64::NAN; 3]
                }
            },
            Reference::Port { t_s, ned, cursor } => {
                match interp_at(t_s.as_slice(), ned.as_slice(), t, cursor) {
                    Some(r) => ned_to_track(&[p[0] - r[0], p[1] - r[1], p[2] - r[2]], psi),
                    None => {
                        self.reference_misses += 1;
                        [f64::NAN; 3]
                    }
                }
            }
            Reference::Points { line, up, hint } => {
                match line.project(&[contact[0], contact[1]], *hint, 64) {
                    Some(pr) => {
                        *hint = Some(pr.segment);
                        chain_ref = pr.chainage_m;
                        // right of travel = right of increasing chainage when the
                        // chainage increases along the travel direction
                        let a = line.ne_m[pr.segment];
                        let b = line.ne_m[pr.segment + 1];
                        let along_ch = (b[0] - a[0]) * psi.cos() + (b[1] - a[1]) * psi.sin();
                        let sgn = if along_ch >= 0.0 { 1.0 } else { -1.0 };
                        match crate::geometry::design::interp_sorted(
                            &line.chainage_m,
                            up,
                            pr.chainage_m,
                        ) {
                            Some(u) => [f64::NAN, sgn * pr.offset_m, -contact[2] - u[0]],
                            None => {
                                self.reference_misses += 1;
                                [f64::NAN; 3]
                            }
                        }
                    }
                    None => [f64::NAN; 3],
                }
            }
        };
        (err, chain_ref)
    }

    /// Pushes the grid points the travelled distance passed since the
    /// previous sample (values interpolated between the two samples); the
    /// first sample of a pass starts the grid at the next multiple.
    fn advance_grid(&mut self, t: f64, dist: f64, vals: &GridVals, out: &mut dyn Output) {
        match self.prev {
            None => {
                // first sample of a pass: the grid starts at the next multiple
                self.next_grid_m = (dist / self.s.grid_m).ceil() * self.s.grid_m;
                if (self.next_grid_m - dist).abs() < 1e-12 {
                    self.push_grid(t, self.next_grid_m, vals, out);
                    self.next_grid_m += self.s.grid_m;
                }
            }
            Some((tp, dp, pv)) => {
                while self.next_grid_m <= dist && dist > dp {
                    let w = (self.next_grid_m - dp) / (dist - dp);
                    let lerp = |a: f64, b: f64| a + w * (b - a);
                    let g = GridVals {
                        err: std::array::from_fn(|k| lerp(pv.err[k], vals.err[k])),
                        std: std::array::from_fn(|k| lerp(pv.std[k], vals.std[k])),
                        contact: std::array::from_fn(|k| lerp(pv.contact[k], vals.contact[k])),
                        chain: lerp(pv.chain, vals.chain),
                    };
                    self.push_grid(lerp(tp, t), self.next_grid_m, &g, out);
                    self.next_grid_m += self.s.grid_m;
                }
            }
        }
    }

    pub(super) fn push_grid(
        &mut self,
        t: f64,
        grid_dist_m: f64,
        g: &GridVals,
        out: &mut dyn Output,
    ) {
        self.grid_points += 1;
        for a in 0..3 {
            self.err[a].push(g.err[a]);
            self.std[a].push(g.std[a]);
        }
        self.ne.push([g.contact[0], g.contact[1]]);
        self.up.push(-g.contact[2]);
        self.chain.push(g.chain);
        self.t_grid.push(t);
        self.pred.push(self.pred_acc);
        self.pred_acc = NO_TERMS;
        self.pass_pushed += 1;
        // ΔV once the window holds two chords (60 m): at the window centre
        if self.ne.len() > 2 * self.chord.chord {
            let mid = self.ne.len() / 2;
            self.irregularity_step(mid, out);
        }
        let n = self.ne.len();
        if n > 2 * self.steps[N_SCALES - 1]
            && grid_dist_m - self.last_report_m >= self.s.report_every_m - 1e-9
        {
            self.last_report_m = grid_dist_m;
            self.publish_report(t, out);
        }
    }

    /// Fit cubics to N, E and up over the window (local coordinate x in
    /// [−1, 1]) and fill the design scratch arrays.
    pub(super) fn fit_design(&mut self) {
        let n = self.ne.len();
        let mid = (n / 2) as f64;
        let h = (n as f64 / 2.0).max(1.0);
        let mut a = Matrix4::<f64>::zeros();
        let mut b = [Vector4::<f64>::zeros(); 3];
        let ne = self.ne.as_slice();
        let up = self.up.as_slice();
        for i in 0..n {
            let x = (i as f64 - mid) / h;
            let p = Vector4::new(1.0, x, x * x, x * x * x);
            a += p * p.transpose();
            b[0] += p * (ne[i][0] - ne[n / 2][0]);
            b[1] += p * (ne[i][1] - ne[n / 2][1]);
            b[2] += p * (up[i] - up[n / 2]);
        }
        let Some(ai) = a.try_inverse() else {
            self.design_ne[..n].copy_from_slice(ne);
            self.design_up[..n].copy_from_slice(up);
            return;
        };
        let c = [ai * b[0], ai * b[1], ai * b[2]];
        for i in 0..n {
            let x = (i as f64 - mid) / h;
            let p = Vector4::new(1.0, x, x * x, x * x * x);
            self.design_ne[i] = [ne[n / 2][0] + c[0].dot(&p), ne[n / 2][1] + c[1].dot(&p)];
            self.design_up[i] = up[n / 2] + c[2].dot(&p);
        }
    }

    /// Evaluate ΔV at every not yet evaluated grid point up to window index
    /// `target` (the window centre while travelling; the newest point at the
    /// end of a pass), against a design fitted over the current window.
    pub(super) fn irregularity_step(&mut self, target: usize, out: &mut dyn Output) {
        let n = self.ne.len();
        if n <= self.chord.chord {
            return;
        }
        let start_abs = self.pass_pushed - n as u64;
        let first = self.next_eval_abs.max(start_abs);
        let last = start_abs + target as u64;
        if first > last {
            return;
        }
        self.fit_design();
        for abs in first..=last {
            self.eval_point((abs - start_abs) as usize, out);
        }
        self.next_eval_abs = last + 1;
    }

    pub(super) fn eval_point(&mut self, mid: usize, out: &mut dyn Output) {
        let n = self.ne.len();
        let limit = self.s.dv_limit_mm * 1e-3;
        for ch in 0..2 {
            let (ne, up) = (self.ne.as_slice(), self.up.as_slice());
            let (dne, dup) = (&self.design_ne[..n], &self.design_up[..n]);
            let v = if ch == 0 {
                delta_v_at(n, self.chord, mid, |i0, i1, i| {
                    versine_vertical(up, i0, i1, i) - versine_vertical(dup, i0, i1, i)
                })
            } else {
                delta_v_at(n, self.chord, mid, |i0, i1, i| {
                    versine_horizontal(ne, i0, i1, i) - versine_horizontal(dne, i0, i1, i)
                })
            };
            let Some(v) = v else { continue };
            let chain = self.chain.as_slice()[mid];
            let t = self.t_grid.as_slice()[mid];
            let ned = [ne[mid][0], ne[mid][1], -up[mid]];
            let r = &mut self.runs[ch];
            if v > limit {
                if !r.active || v > r.peak {
                    *r = Run {
                        active: true,
                        peak: v,
                        chain,
                        t_s: t,
                        ned,
                    };
                }
            } else if r.active {
                let r = *r;
                self.runs[ch].active = false;
                self.emit_event(ch, &r, out);
            }
        }
    }

    /// End of a pass: evaluate the points not yet evaluated, close the runs.
    pub(super) fn finish_pass(&mut self, out: &mut dyn Output) {
        let n = self.ne.len();
        if n > 0 {
            self.irregularity_step(n - 1, out);
        }
        self.flush_runs(out);
    }

    pub(super) fn emit_event(&mut self, ch: usize, r: &Run, out: &mut dyn Output) {
        self.events += 1;
        if !self.irr_connected {
            return;
        }
        let origin = self.origin.unwrap_or_default();
        let blh = blh_from_ned_offset(&Vector3::from(origin), &Vector3::from(r.ned));
        let ev = IrregularityEvent {
            header: Header {
                t_s: r.t_s,
                ..Default::default()
            },
            chainage_m: r.chain,
            lat_rad: blh[0],
            lon_rad: blh[1],
            h_m: blh[2],
            value_m: r.peak,
            limit_m: self.s.dv_limit_mm * 1e-3,
            indicator: indicator::SHORTWAVE_30M,
            channel: if ch == 0 {
                irr_channel::VERTICAL
            } else {
                irr_channel::LATERAL
            },
            _pad: [0; 6],
        };
        out.publish(OUT_IRREGULARITY, MsgRef::Irregularity(&ev));
    }

    pub(super) fn flush_runs(&mut self, out: &mut dyn Output) {
        for ch in 0..2 {
            if self.runs[ch].active {
                let r = self.runs[ch];
                self.runs[ch].active = false;
                self.emit_event(ch, &r, out);
            }
        }
    }
}

/// The position std (N, E, D) in the track frame of heading `psi`: along,
/// lateral (the N/E cross term is not in the message: taken as zero),
/// vertical.
fn track_frame_std(psi: f64, sd: &[f64; 3]) -> [f64; 3] {
    let (sn, cs) = psi.sin_cos();
    [
        (cs * cs * sd[0] * sd[0] + sn * sn * sd[1] * sd[1]).sqrt(),
        (sn * sn * sd[0] * sd[0] + cs * cs * sd[1] * sd[1]).sqrt(),
        sd[2],
    ]
}
