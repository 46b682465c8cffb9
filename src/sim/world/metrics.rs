//! Statistics of a formation run that the summary reports: convergence time, clearance,
//! time in the u^D clamp, and an exponential-rate fit of V₂ beside the theorem's λ.

use super::FormationFrame;
use super::structure::Structure;

/// |r_e − c| below this counts as converged [m].
pub const CONVERGED_RANGE_M: f64 = 0.1;
/// |θ_le| and |ψ_le| below this count as converged [rad] (1°).
pub const CONVERGED_ANGLE_RAD: f64 = std::f64::consts::PI / 180.0;

/// A least-squares fit of ln V₂(t) = ln V₀ − rate·t over a window of recorded samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateFit {
    /// Fitted decay rate [1/s] (compare with λ of Eq. 30).
    pub rate_per_s: f64,
    /// Window start [s]: after the last actuator saturation or clamp.
    pub from_s: f64,
    /// Window end [s]: V₂ came within 10× of its floor (the smallest value before the leaders'
    /// motion next changes) or fell by 10⁶, whichever is first.
    pub to_s: f64,
    /// Samples in the window.
    pub samples: usize,
}

/// Fits the decay rate of `samples` (t [s], V₂) from `from_s`, stopping before `stop_before`
/// (a motion change) and once V₂ is within 10× of the floor it settles on (on the 6-DOF plant
/// the design model's mismatch leaves a small residual) or has fallen by 10⁶ (rounding noise).
pub fn fit_decay_rate(samples: &[(f64, f64)], from_s: f64, stop_before: &[f64]) -> Option<RateFit> {
    let start = samples.iter().position(|&(t, v)| t >= from_s && v > 0.0)?;
    let (t0, v0) = samples[start];
    let next_switch = stop_before.iter().copied().filter(|&s| s > t0).fold(f64::INFINITY, f64::min);
    let segment = samples[start..].iter().take_while(|&&(t, _)| t < next_switch);
    let settled = segment.clone().map(|&(_, v)| v).fold(f64::INFINITY, f64::min);
    let floor = (v0 * 1e-6).max(10.0 * settled).max(1e-300);
    let window: Vec<(f64, f64)> = segment.copied().take_while(|&(_, v)| v > floor).collect();
    if window.len() < 5 {
        return None;
    }
    let n = window.len() as f64;
    let (st, sy) = window.iter().fold((0.0, 0.0), |(a, b), &(t, v)| (a + t, b + v.ln()));
    let (mt, my) = (st / n, sy / n);
    let (sxy, sxx) = window.iter().fold((0.0, 0.0), |(a, b), &(t, v)| {
        (a + (t - mt) * (v.ln() - my), b + (t - mt) * (t - mt))
    });
    Some(RateFit {
        rate_per_s: -sxy / sxx,
        from_s: t0,
        to_s: window[window.len() - 1].0,
        samples: window.len(),
    })
}

#[derive(Debug, Clone)]
pub(super) struct VehicleMetrics {
    /// Per motion segment: the last time the vehicle was outside the converged band [s].
    pub last_unconverged_s: Vec<Option<f64>>,
    /// Per motion segment: whether the vehicle was converged at the segment's last step.
    pub converged_at_end: Vec<bool>,
    pub min_clearance_m: Vec<f64>,
    pub collided: bool,
    pub clamped_s: f64,
    /// Last time an actuator was at its limit or the clamp was active [s].
    pub last_constrained_s: Option<f64>,
    /// (t, this vehicle's V₂) at every recorded frame.
    pub v2_samples: Vec<(f64, f64)>,
    pub last: FormationFrame,
}

/// Statistics of all vehicles of a formation run.
#[derive(Debug, Clone)]
pub(super) struct FormationMetrics {
    pub lambda_per_s: f64,
    /// Times at which the leaders' motion changes [s].
    pub switch_times_s: Vec<f64>,
    /// Start of each motion segment [s] (0 first).
    pub segment_starts_s: Vec<f64>,
    pub vehicles: Vec<VehicleMetrics>,
    /// (t, Σ V₂) at every recorded frame.
    pub total_v2: Vec<(f64, f64)>,
}

impl FormationMetrics {
    pub(super) fn new(
        n_vehicles: usize,
        n_obstacles: usize,
        lambda_per_s: f64,
        structure: &Structure,
    ) -> Self {
        let n_segments = structure.motion.len();
        let v = VehicleMetrics {
            last_unconverged_s: vec![None; n_segments],
            converged_at_end: vec![false; n_segments],
            min_clearance_m: vec![f64::INFINITY; n_obstacles],
            collided: false,
            clamped_s: 0.0,
            last_constrained_s: None,
            v2_samples: Vec::new(),
            last: FormationFrame::default(),
        };
        Self {
            lambda_per_s,
            switch_times_s: structure.motion.iter().skip(1).map(|m| m.from_s).collect(),
            segment_starts_s: structure.motion.iter().map(|m| m.from_s).collect(),
            vehicles: vec![v; n_vehicles],
            total_v2: Vec::new(),
        }
    }

    /// Takes in vehicle `i`'s quantities at `t_s` (`record`: this frame is recorded).
    #[allow(clippy::too_many_arguments, reason = "one call site, every argument a distinct input")]
    pub(super) fn observe(
        &mut self,
        i: usize,
        t_s: f64,
        dt_s: f64,
        f: &FormationFrame,
        clearances: &[f64],
        saturated: [bool; 3],
        record: bool,
    ) {
        let segment = self.segment_starts_s.partition_point(|&s| s <= t_s + 1e-9).saturating_sub(1);
        let m = &mut self.vehicles[i];
        let converged = is_converged(f);
        if !converged {
            m.last_unconverged_s[segment] = Some(t_s);
        }
        m.converged_at_end[segment] = converged;
        for (min, &c) in m.min_clearance_m.iter_mut().zip(clearances) {
            *min = min.min(c);
            m.collided |= c <= 0.0;
        }
        if f.u_d_clamped {
            m.clamped_s += dt_s;
        }
        if f.u_d_clamped || saturated.iter().any(|&s| s) {
            m.last_constrained_s = Some(t_s);
        }
        if record {
            m.v2_samples.push((t_s, f.v2));
            if i == 0 {
                self.total_v2.push((t_s, f.v2));
            } else if let Some(last) = self.total_v2.last_mut() {
                last.1 += f.v2;
            }
        }
        m.last = *f;
    }

    /// One more obstacle (an operator's): its clearances start at +∞.
    pub(super) fn add_obstacle(&mut self) {
        for m in &mut self.vehicles {
            m.min_clearance_m.push(f64::INFINITY);
        }
    }

    /// Takes back [`Self::add_obstacle`].
    pub(super) fn remove_last_obstacle(&mut self) {
        for m in &mut self.vehicles {
            m.min_clearance_m.pop();
        }
    }

    /// The motion plan changes at `t_s` (an operator's `append_motion`): segments that would
    /// have started from then on are dropped, and a new one starts at `t_s`.
    pub(super) fn replace_plan_from(&mut self, t_s: f64) {
        let keep = self.segment_starts_s.partition_point(|&s| s < t_s - 1e-9);
        self.segment_starts_s.truncate(keep);
        self.segment_starts_s.push(t_s);
        self.switch_times_s.retain(|&s| s < t_s - 1e-9);
        if t_s > 0.0 {
            self.switch_times_s.push(t_s);
        }
        for m in &mut self.vehicles {
            m.last_unconverged_s.truncate(keep);
            m.last_unconverged_s.push(None);
            m.converged_at_end.truncate(keep);
            m.converged_at_end.push(false);
        }
    }

    /// Vehicle `i`'s convergence time in each motion segment, from the segment's start [s]:
    /// the first instant after which it stayed converged to the segment's end; `None` where it
    /// was not converged at that end. Element 0 is the convergence time from t = 0.
    pub(super) fn converged_s(&self, i: usize, dt_s: f64) -> Vec<Option<f64>> {
        let m = &self.vehicles[i];
        self.segment_starts_s
            .iter()
            .enumerate()
            .map(|(k, &start)| {
                m.converged_at_end[k]
                    .then(|| m.last_unconverged_s[k].map_or(0.0, |t| t + dt_s - start))
            })
            .collect()
    }

    /// The V₂ rate fit of vehicle `i`.
    pub(super) fn vehicle_fit(&self, i: usize) -> Option<RateFit> {
        let m = &self.vehicles[i];
        fit_decay_rate(
            &m.v2_samples,
            m.last_constrained_s.map_or(0.0, |t| t + 1e-9),
            &self.switch_times_s,
        )
    }

    /// The fit of the total V₂ (Eq. 25 summed over the vehicles).
    pub(super) fn total_fit(&self) -> Option<RateFit> {
        let from = self.vehicles.iter().filter_map(|m| m.last_constrained_s).fold(0.0, f64::max);
        fit_decay_rate(&self.total_v2, from + 1e-9, &self.switch_times_s)
    }
}

/// |r_e − c| < 0.1 m and |θ_le|, |ψ_le| < 1°.
fn is_converged(f: &FormationFrame) -> bool {
    f.range_error_m.abs() < CONVERGED_RANGE_M
        && f.theta_le_rad.abs() < CONVERGED_ANGLE_RAD
        && f.psi_le_rad.abs() < CONVERGED_ANGLE_RAD
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_recovers_a_known_rate_and_stops_at_the_floor_and_switches() {
        let samples: Vec<(f64, f64)> = (0..1000)
            .map(|k| {
                let t = k as f64 * 0.1;
                (t, 7.0 * (-2.0 * t).exp() + 1e-20)
            })
            .collect();
        let fit = fit_decay_rate(&samples, 0.0, &[]).unwrap();
        assert!((fit.rate_per_s - 2.0).abs() < 1e-9, "{fit:?}");
        assert!(fit.to_s < 7.0, "stops once V fell by 1e6: {fit:?}");
        let fit = fit_decay_rate(&samples, 1.0, &[3.0]).unwrap();
        assert!(fit.from_s >= 1.0 && fit.to_s < 3.0);
        assert!(fit_decay_rate(&samples, 200.0, &[]).is_none());
    }
}
