//! The virtual structure [Li2020, Sec. 3]: one virtual leader per vehicle, moved by a motion
//! schedule shared by all leaders. Leader position, velocity and acceleration are exact (closed
//! form per segment), never differentiated numerically.
//!
//! | symbol | meaning | unit | frame |
//! |---|---|---|---|
//! | P_d | leader position | m | NED |
//! | u_ld, θ_ld, ψ_ld | leader speed, flight-path pitch, course | m/s, rad | NED |
//! | ψ̇_s | the structure's yaw rate in a segment | rad/s | about NED z |
//!
//! Each segment holds speed and pitch constant and turns at a constant yaw rate, so the
//! structure's reference point flies a straight line or a helix:
//! ṗ = u (cθ cψ, cθ sψ, −sθ), ψ(t) = ψ₀ + ψ̇ (t − t₀). By default the structure translates
//! (every leader has the same velocity, as in the paper's Section 5); with `rigid` the offsets
//! from the structure's centroid rotate with its course and pitch.

use crate::sim::control::{LeaderMotion, wrap_angle};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// `structure` in a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Structure {
    /// Initial leader positions [m], NED, one per vehicle in order.
    pub leaders_m: Vec<[f64; 3]>,
    /// Motion schedule, sorted by `from_s`, the first at 0.
    pub motion: Vec<MotionSegment>,
    /// Whether the offsets rotate with the structure (beyond the paper). Default false: the
    /// structure translates.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub rigid: bool,
}

/// One segment of the motion schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionSegment {
    /// Start [s].
    pub from_s: f64,
    /// Speed of the structure u_ld [m/s] > 0.
    pub speed_mps: f64,
    /// Flight-path pitch θ_ld [deg] (positive climbs), |θ| < 90.
    #[serde(default)]
    pub pitch_deg: f64,
    /// Course ψ_ld at `from_s` [deg]; absent: continue from the previous segment (0 at first).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_deg: Option<f64>,
    /// Yaw rate ψ̇_ld [deg/s] (negative turns to port); absent: 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_rate_dps: Option<f64>,
}

/// A segment compiled to radians, with the structure's state at its start.
#[derive(Debug, Clone, Copy)]
struct Segment {
    t0: f64,
    u: f64,
    theta: f64,
    /// (sin θ, cos θ), formed once.
    theta_sin_cos: (f64, f64),
    psi0: f64,
    psi_rate: f64,
    /// Reference-point position at t0.
    p0: Vector3<f64>,
}

/// The virtual structure, ready to be queried at any time.
#[derive(Debug, Clone)]
pub struct VirtualStructure {
    segments: Vec<Segment>,
    /// Leader offsets from the reference point (the leaders' centroid at t = 0).
    offsets: Vec<Vector3<f64>>,
    rigid: bool,
    /// R(ψ, θ) of the first segment, to express offsets in the structure's own frame.
    r0_t: Matrix3<f64>,
}

/// sin(x)/x, 1 at 0.
fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-6 { 1.0 - x * x / 6.0 } else { x.sin() / x }
}

/// R(ψ, θ) = R_z(ψ) R_y(θ): the structure's frame (x along its velocity).
fn course_rotation(psi: f64, theta: f64) -> Matrix3<f64> {
    let (sp, cp) = psi.sin_cos();
    let (st, ct) = theta.sin_cos();
    Matrix3::new(cp * ct, -sp, cp * st, sp * ct, cp, sp * st, -st, 0.0, ct)
}

impl Segment {
    /// Reference-point position, velocity and acceleration at `t` ≥ t0, and ψ(t).
    fn at(&self, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>, f64) {
        let tau = t - self.t0;
        let (st, ct) = self.theta_sin_cos;
        let psi = self.psi0 + self.psi_rate * tau;
        let (sp, cp) = psi.sin_cos();
        // ∫ cos(ψ₀ + r s) ds = τ cos(ψ₀ + rτ/2) sinc(rτ/2), likewise for sin: exact, and
        // well-conditioned as r → 0.
        let half = 0.5 * self.psi_rate * tau;
        let (s_mid, c_mid) = (self.psi0 + half).sin_cos();
        let chord = tau * sinc(half);
        let p = self.p0
            + Vector3::new(
                self.u * ct * c_mid * chord,
                self.u * ct * s_mid * chord,
                -self.u * st * tau,
            );
        let v = Vector3::new(self.u * ct * cp, self.u * ct * sp, -self.u * st);
        let a = Vector3::new(-self.u * ct * sp, self.u * ct * cp, 0.0) * self.psi_rate;
        (p, v, a, psi)
    }
}

impl VirtualStructure {
    /// Compiles a validated `Structure`.
    pub fn new(spec: &Structure) -> Self {
        let n = spec.leaders_m.len().max(1) as f64;
        let origin = spec.leaders_m.iter().map(|l| Vector3::from(*l)).sum::<Vector3<f64>>() / n;
        let mut segments: Vec<Segment> = Vec::with_capacity(spec.motion.len());
        for m in &spec.motion {
            let (p0, psi_prev) = match segments.last() {
                Some(prev) => {
                    let (p, _, _, psi) = prev.at(m.from_s);
                    (p, psi)
                }
                None => (origin, 0.0),
            };
            segments.push(Segment {
                t0: m.from_s,
                u: m.speed_mps,
                theta: m.pitch_deg.to_radians(),
                theta_sin_cos: m.pitch_deg.to_radians().sin_cos(),
                psi0: m.yaw_deg.map(f64::to_radians).unwrap_or(psi_prev),
                psi_rate: m.yaw_rate_dps.unwrap_or(0.0).to_radians(),
                p0,
            });
        }
        let first = segments[0];
        Self {
            offsets: spec.leaders_m.iter().map(|l| Vector3::from(*l) - origin).collect(),
            rigid: spec.rigid,
            r0_t: course_rotation(first.psi0, first.theta).transpose(),
            segments,
        }
    }

    /// Moves leader `i`'s node: its offset from the reference point becomes `offset_m` [m]
    /// (the frame of `Structure::leaders_m`). The leader jumps there; the law closes the gap
    /// as it closes any initial error.
    pub fn set_offset(&mut self, i: usize, offset_m: Vector3<f64>) {
        self.offsets[i] = offset_m;
    }

    /// The plan from `t_s` on becomes `m` (its `from_s` is `t_s`): segments that start at or
    /// after `t_s` are dropped, and the reference point flies on from where the plan has it at
    /// `t_s`, so every leader's path stays continuous.
    pub fn replace_from(&mut self, t_s: f64, m: &MotionSegment) {
        let (p0, _, _, psi_prev) = self.segment(t_s).at(t_s);
        let keep = self.segments.partition_point(|s| s.t0 < t_s - 1e-9);
        self.segments.truncate(keep);
        let theta = m.pitch_deg.to_radians();
        self.segments.push(Segment {
            t0: t_s,
            u: m.speed_mps,
            theta,
            theta_sin_cos: theta.sin_cos(),
            psi0: m.yaw_deg.map(f64::to_radians).unwrap_or(psi_prev),
            psi_rate: m.yaw_rate_dps.unwrap_or(0.0).to_radians(),
            p0,
        });
    }

    /// Number of motion segments in the plan.
    pub fn n_segments(&self) -> usize {
        self.segments.len()
    }

    /// Number of leaders.
    pub fn n_leaders(&self) -> usize {
        self.offsets.len()
    }

    fn segment(&self, t: f64) -> &Segment {
        let idx = self.segments.partition_point(|s| s.t0 <= t + 1e-9);
        &self.segments[idx.saturating_sub(1)]
    }

    /// Leader `i` at time `t_s`.
    pub fn leader(&self, i: usize, t_s: f64) -> LeaderMotion {
        let seg = self.segment(t_s);
        let (p, v, a, psi_s) = seg.at(t_s);
        let offset = self.offsets[i];
        if !self.rigid {
            // Translating structure: every leader moves with the reference point.
            return LeaderMotion {
                position: p + offset,
                velocity: v,
                acceleration: a,
                u: seg.u,
                theta: seg.theta,
                psi: psi_s,
                theta_dot: 0.0,
                psi_dot: seg.psi_rate,
            };
        }
        // Rigid: d(t) = R(ψ, θ) R₀ᵀ d₀; within a segment θ is constant and ψ̇ = r, so
        // ḋ = r ẑ × d and d̈ = −r² (d_x, d_y, 0).
        let d = course_rotation(psi_s, seg.theta) * self.r0_t * offset;
        let r = seg.psi_rate;
        let d_dot = Vector3::new(-d.y, d.x, 0.0) * r;
        let d_ddot = Vector3::new(-d.x, -d.y, 0.0) * (r * r);
        let velocity = v + d_dot;
        let acceleration = a + d_ddot;
        let (u, theta, psi_raw, theta_dot, psi_dot) = spherical(&velocity, &acceleration);
        // Unwrap the leader's course next to the structure's.
        let psi = psi_s + wrap_angle(psi_raw - psi_s);
        LeaderMotion { position: p + d, velocity, acceleration, u, theta, psi, theta_dot, psi_dot }
    }
}

/// (u, θ, ψ) of a velocity and their rates from the acceleration (the spherical coordinates
/// of Eq. (4)): u = ‖v‖, θ = atan2(−v_z, ‖v_xy‖), ψ = atan2(v_y, v_x).
pub fn spherical(v: &Vector3<f64>, a: &Vector3<f64>) -> (f64, f64, f64, f64, f64) {
    let u = v.norm();
    let h = v.x.hypot(v.y);
    let theta = (-v.z).atan2(h);
    let psi = v.y.atan2(v.x);
    if u == 0.0 || h == 0.0 {
        return (u, theta, psi, 0.0, 0.0);
    }
    let h_dot = (v.x * a.x + v.y * a.y) / h;
    let theta_dot = (-h * a.z + v.z * h_dot) / (u * u);
    let psi_dot = (v.x * a.y - v.y * a.x) / (h * h);
    (u, theta, psi, theta_dot, psi_dot)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Structure {
        Structure {
            leaders_m: vec![
                [50.0, 30.0, 18.0],
                [50.0, 0.0, 1.0],
                [65.0, 0.0, 27.0],
                [35.0, 0.0, 27.0],
            ],
            motion: vec![
                MotionSegment {
                    from_s: 0.0,
                    speed_mps: 3.0,
                    pitch_deg: 0.0,
                    yaw_deg: Some(0.0),
                    yaw_rate_dps: None,
                },
                MotionSegment {
                    from_s: 120.0,
                    speed_mps: 3.0,
                    pitch_deg: -15.0,
                    yaw_deg: None,
                    yaw_rate_dps: Some(-0.06f64.to_degrees()),
                },
            ],
            rigid: false,
        }
    }

    #[test]
    fn paper_structure_straight_then_descending_helix() {
        let s = VirtualStructure::new(&paper());
        let l = s.leader(1, 100.0);
        assert!((l.position - Vector3::new(350.0, 0.0, 1.0)).norm() < 1e-9);
        // Continuous at the switch; then a helix: radius u cosθ / |r| = 48.30 m, sinking
        // (z grows) at u sin 15° = 0.776 m/s, turning to port.
        let before = s.leader(1, 120.0 - 1e-6).position;
        let after = s.leader(1, 120.0).position;
        assert!((before - after).norm() < 1e-5);
        let radius = 3.0 * 15f64.to_radians().cos() / 0.06;
        assert!((radius - 48.30).abs() < 0.01);
        let period = 2.0 * std::f64::consts::PI / 0.06;
        let one_turn = s.leader(1, 120.0 + period);
        assert!(
            (one_turn.position.x - after.x).abs() < 1e-8
                && (one_turn.position.y - after.y).abs() < 1e-8
        );
        assert!(
            (one_turn.position.z - after.z - 0.776 * period).abs() < 0.05 * period * 0.01 + 0.1
        );
        let quarter = s.leader(1, 120.0 + period / 4.0);
        assert!((quarter.position.y - (after.y - radius)).abs() < 1e-8, "turns to port (−y)");
        assert!(quarter.psi < 0.0 && (quarter.psi_dot + 0.06).abs() < 1e-15);
        assert!((quarter.theta + 15f64.to_radians()).abs() < 1e-15);
    }

    #[test]
    fn velocity_and_acceleration_are_the_derivatives_of_position() {
        for rigid in [false, true] {
            let mut spec = paper();
            spec.rigid = rigid;
            let s = VirtualStructure::new(&spec);
            for i in 0..4 {
                for t in [10.0, 150.0, 201.3] {
                    let h = 1e-4;
                    let (lm, l, lp) = (s.leader(i, t - h), s.leader(i, t), s.leader(i, t + h));
                    let v_fd = (lp.position - lm.position) / (2.0 * h);
                    let a_fd = (lp.velocity - lm.velocity) / (2.0 * h);
                    assert!((v_fd - l.velocity).norm() < 1e-6, "rigid={rigid} i={i} t={t}: v");
                    assert!((a_fd - l.acceleration).norm() < 1e-6, "rigid={rigid} i={i} t={t}: a");
                    let psi_fd = (lp.psi - lm.psi) / (2.0 * h);
                    assert!((psi_fd - l.psi_dot).abs() < 1e-6, "rigid={rigid} i={i}: ψ̇");
                    let theta_fd = (lp.theta - lm.theta) / (2.0 * h);
                    assert!((theta_fd - l.theta_dot).abs() < 1e-6, "rigid={rigid} i={i}: θ̇");
                }
            }
        }
    }

    #[test]
    fn a_replaced_plan_is_continuous_and_flies_the_new_segment() {
        let mut s = VirtualStructure::new(&paper());
        let before = s.leader(2, 60.0);
        let new = MotionSegment {
            from_s: 60.0,
            speed_mps: 1.5,
            pitch_deg: 0.0,
            yaw_deg: Some(90.0),
            yaw_rate_dps: None,
        };
        s.replace_from(60.0, &new);
        // The helix planned from 120 s is gone; one segment starts at 60 s.
        assert_eq!(s.n_segments(), 2);
        let at = s.leader(2, 60.0);
        assert!((at.position - before.position).norm() < 1e-12);
        let later = s.leader(2, 160.0);
        let expected = before.position + Vector3::new(0.0, 150.0, 0.0);
        assert!((later.position - expected).norm() < 1e-9, "{:?}", later.position);
        assert!((later.psi - std::f64::consts::FRAC_PI_2).abs() < 1e-15 && later.u == 1.5);
        // Replacing at 0 replaces the whole plan.
        s.replace_from(0.0, &new);
        assert_eq!(s.n_segments(), 1);
        // A node moved: the leader is at the reference point plus the new offset.
        let mut s = VirtualStructure::new(&paper());
        let origin = s.leader(0, 10.0).position - s.offsets[0];
        s.set_offset(0, Vector3::new(0.0, -20.0, 5.0));
        assert!(
            (s.leader(0, 10.0).position - origin - Vector3::new(0.0, -20.0, 5.0)).norm() < 1e-12
        );
    }

    #[test]
    fn rigid_structure_keeps_its_shape_and_rotates_with_its_course() {
        let mut spec = paper();
        spec.rigid = true;
        let s = VirtualStructure::new(&spec);
        let dist = |t: f64| (s.leader(0, t).position - s.leader(2, t).position).norm();
        assert!((dist(0.0) - dist(250.0)).abs() < 1e-9);
        // Translating: offsets never rotate.
        let tr = VirtualStructure::new(&paper());
        let off = |t: f64| tr.leader(0, t).position - tr.leader(1, t).position;
        assert!((off(0.0) - off(250.0)).norm() < 1e-9);
    }
}
