//! The formation controller of [Li2020]: spherical path following by backstepping, with the
//! obstacle potential of Eq. (14).
//!
//! | symbol | meaning | unit | frame |
//! |---|---|---|---|
//! | e = P_d − P, r_e | error to the leader, its norm (Eq. 5) | m | NED |
//! | θ_b, ψ_b | elevation and bearing of the leader seen from the vehicle (Eq. 7) | rad | NED |
//! | u_l, θ_l, ψ_l | speed, flight-path pitch, course of the vehicle (Eq. 3) | m/s, rad | NED |
//! | θ_a, ψ_a | angle of attack and sideslip terms of Eq. (3) | rad | body |
//! | u^D, θ^D, ψ^D | desired speed (Eq. 9) and attitude (θ_b, ψ_b or θ_ld, ψ_ld) | m/s, rad | |
//! | u_le, θ_le, ψ_le | u^D − u_l, θ^D − θ_l, ψ^D − ψ_l | m/s, rad | |
//! | α_q, α_r | virtual controls of Step 1 (Eqs. 20, 21) | rad/s | body |
//! | e_q, e_r | α_q − q and α_r cos θ − r (misprint fixes 1, 2) | rad/s | body |
//! | A | Σ_q ∂f_p/∂r_qe (P_iq − P)/r_qe, the potential's gradient vector (Eq. 17) | 1 | NED |
//! | V₂ | the Lyapunov function of Eq. (25) | – | |
//!
//! Misprints of the paper, fixed as `docs/controller.md` ("Misprints") explains:
//! 1. "α_q = q̇ + e_q" means e_q = α_q − q (Eq. 23 confirms); likewise for yaw.
//! 2. Yaw enters Eq. (11) as r sec θ, so α_r commands r sec θ: r_ref = α_r cos θ,
//!    e_r = r_ref − r, ṙ_ref = cos θ α̇_r − sin θ θ̇ α_r, and Eq. (28) becomes
//!    τ_r = b_r⁻¹[ṙ_ref − f_r + γ_r⁻¹(k_r e_r + γ_ψ sec θ ψ_le)].
//! 3. The cross terms of (22)/(26) are +γ_θ θ_le e_q and +γ_ψ ψ_le e_r; (27)/(28) cancel them.
//! 4. f_ul = (u f_u + v f_v + w f_w)/u_l (the printed sign of the f_w term is wrong).
//!
//! Identity used for Eq. (8)–(9): u_ld A = Ṗ_d · e / r_e (A is the cosine between the leader's
//! velocity and the line of sight), so u̇^D follows from the exact leader acceleration.
//!
//! [Li2020]: *3D Formation Control of Multiple Torpedo-type Underactuated AUVs* (authors, venue
//! and year not verified: `docs/controller.md`, "References"; equation numbers are the paper's).

use super::potential::Potential;
use crate::sim::model::{Actuators, EulerTrig, Plant, VehicleState};
use nalgebra::{Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// `"control": {"kind": "formation", ...}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Formation {
    /// Attitude objective: path following (the paper) or path tracking.
    #[serde(default)]
    pub mode: Mode,
    /// Gains; every one defaults to the paper's value.
    #[serde(default)]
    pub gains: Gains,
    /// The obstacle potential f_p.
    #[serde(default)]
    pub potential: Potential,
    /// Speed scheduling of the gains: a factor s (1 = the paper), or `"auto"` = u_ld / 3 m/s.
    #[serde(default)]
    pub gain_schedule: GainSchedule,
    /// Lower clamp of u^D [m/s] (Assumption 1 needs u > 0); null: no clamp. Default 0.3.
    #[serde(default = "default_u_min")]
    pub u_min_mps: Option<f64>,
    /// Upper clamp of u^D [m/s]; null (default): none.
    #[serde(default)]
    pub u_max_mps: Option<f64>,
    /// How α̇_q and ṙ_ref are obtained.
    #[serde(default)]
    pub derivatives: Derivatives,
    /// The second-order command filter (used when `derivatives` is `command_filter`).
    #[serde(default)]
    pub command_filter: FilterSpec,
    /// Assumption 3's trigger; absent: off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trapped: Option<TrappedRule>,
    /// Which velocity the model terms of the law are evaluated with, in a current.
    /// Default `water`. Identical in still water.
    #[serde(default, skip_serializing_if = "VelocitySource::is_default")]
    pub velocity_source: VelocitySource,
    /// How a virtual-leader sample from the acoustic link is brought to the present.
    /// Default `none` (used as received).
    #[serde(default, skip_serializing_if = "LeaderPrediction::is_default")]
    pub leader_prediction: LeaderPrediction,
}

/// `control.leader_prediction`: what the vehicle does with the age τ = t − t_s of the leader
/// sample it holds (`world::prediction`). Without an acoustic link the leader is exact and
/// this does nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LeaderPrediction {
    /// The sample as received, P_d(t_s) (zero-order hold): the formation trails its leaders by
    /// about u_ld (L + T/2).
    #[default]
    None,
    /// The structure's motion plan (which the vessel sends, and the vehicle knows) carried
    /// from t_s to t: P_d(t_s) + P_plan(t) − P_plan(t_s), rates and angles of the plan at t.
    MotionPlan,
    /// Second order from the sample's own rates: P_d + Ṗ_d τ + ½ P̈_d τ², Ṗ_d + P̈_d τ.
    Extrapolate,
}

impl LeaderPrediction {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// `control.velocity_source`: what the law knows of the vehicle's velocity through the water
/// ν_r, which its hydrodynamic terms need (`docs/currents.md`). The kinematic terms (Eq. 3's
/// u_l, θ_l, ψ_l and ė) always use the velocity over ground ν (bottom lock).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VelocitySource {
    /// The model terms at ν over ground, as if the water were still (the paper; fails to
    /// converge in a steady current, kept for comparison).
    Ground,
    /// The model terms at the true ν_r (a DVL in water track beside bottom lock: a REMUS 100
    /// measures both). The default.
    #[default]
    Water,
    /// The model terms at ν − [Rᵀ v̂_c; 0], v̂_c from the vehicle's current observer
    /// (`world::current_observer`).
    Estimated,
}

impl VelocitySource {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

fn default_u_min() -> Option<f64> {
    Some(0.3)
}

impl Default for Formation {
    fn default() -> Self {
        Self {
            mode: Mode::default(),
            gains: Gains::default(),
            potential: Potential::default(),
            gain_schedule: GainSchedule::default(),
            u_min_mps: default_u_min(),
            u_max_mps: None,
            derivatives: Derivatives::default(),
            command_filter: FilterSpec::default(),
            trapped: None,
            velocity_source: VelocitySource::default(),
            leader_prediction: LeaderPrediction::default(),
        }
    }
}

/// Attitude objective (Section 2.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// (θ^D, ψ^D) = (θ_b, ψ_b): point at the leader (the paper's choice).
    #[default]
    PathFollowing,
    /// (θ^D, ψ^D) = (θ_ld, ψ_ld): fly the leader's attitude. Theorem 1 does not cover it.
    PathTracking,
}

/// How the derivatives of the virtual controls are obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Derivatives {
    /// A second-order command filter per virtual control (default).
    #[default]
    CommandFilter,
    /// Verification mode: α̇ as the directional derivative of the closed-form α(x, t) along
    /// the plant's own ẋ (central differences, step 1e-5 s), with the
    /// dependence of ẋ on the fin commands solved exactly (it is linear).
    Differentiated,
}

/// `command_filter`: natural frequency and damping.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterSpec {
    /// ω_n [rad/s]. Default 45.
    #[serde(default = "default_omega")]
    pub omega_radps: f64,
    /// ζ. Default 1 (critically damped).
    #[serde(default = "default_zeta")]
    pub zeta: f64,
}

fn default_omega() -> f64 {
    45.0
}
fn default_zeta() -> f64 {
    1.0
}

impl Default for FilterSpec {
    fn default() -> Self {
        Self { omega_radps: default_omega(), zeta: default_zeta() }
    }
}

/// Assumption 3's trigger: a vehicle whose range stays above `range_m` for more than
/// `duration_s` while an obstacle's potential acts on it is trapped: u^D = 0 from then on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrappedRule {
    /// Range threshold [m]. Default 30.
    #[serde(default = "default_trapped_range")]
    pub range_m: f64,
    /// Time above it [s]. Default 20.
    #[serde(default = "default_trapped_duration")]
    pub duration_s: f64,
    /// What the vessel does with a trapped vehicle (Remark 4). Default `coast`.
    #[serde(default, skip_serializing_if = "TrappedPolicy::is_default")]
    pub policy: TrappedPolicy,
}

impl Default for TrappedRule {
    fn default() -> Self {
        Self {
            range_m: default_trapped_range(),
            duration_s: default_trapped_duration(),
            policy: TrappedPolicy::default(),
        }
    }
}

/// `control.trapped.policy`: the surface vessel's answer to a trapped vehicle (Assumption 3
/// and Remark 4); the other vehicles carry on either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrappedPolicy {
    /// Assumption 3: u^D = 0; thrust and fins go to zero and the vehicle coasts.
    #[default]
    Coast,
    /// Remark 4's recall: the vehicle turns away from the nearest obstacle it knows and climbs
    /// to the surface on the REMUS autopilot (`world::recovery`), then stops there to be
    /// recovered.
    Surface,
    /// Remark 4's re-plan: a new virtual leader around the obstacle the vehicle knows, then
    /// back to its node (`world::recovery`); the vehicle flies the law all along.
    Replan,
}

impl TrappedPolicy {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

fn default_trapped_range() -> f64 {
    30.0
}
fn default_trapped_duration() -> f64 {
    20.0
}

/// Gain scheduling on the leader's speed (`docs/controller.md`, "Speed-scheduled gains").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum GainSchedule {
    /// `"auto"`: s = u_ld / 3 m/s (the paper's scenario speed).
    Auto(AutoTag),
    /// A fixed factor s > 0; 1 = the paper's gains.
    Factor(f64),
}

/// The literal `"auto"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AutoTag {
    /// `"auto"`.
    Auto,
}

impl Default for GainSchedule {
    fn default() -> Self {
        GainSchedule::Factor(1.0)
    }
}

/// The leader speed at which the paper's gains were tuned [m/s].
pub const PAPER_SPEED_MPS: f64 = 3.0;

impl GainSchedule {
    /// s for a leader at `u_ld_mps`.
    pub fn factor(&self, u_ld_mps: f64) -> f64 {
        match self {
            GainSchedule::Auto(_) => u_ld_mps / PAPER_SPEED_MPS,
            GainSchedule::Factor(s) => *s,
        }
    }
}

/// The design parameters of Sections 4–5 (contract names; defaults = the paper's values).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// k_R [1/s] (Eq. 9). Paper: 1.7.
    #[serde(rename = "k_R", default = "d_k_range")]
    pub k_range: f64,
    /// k_u (Eq. 19). Paper: 425.
    #[serde(default = "d_k_u")]
    pub k_u: f64,
    /// k_θ (Eq. 20). Paper: 255.
    #[serde(default = "d_k_angle")]
    pub k_theta: f64,
    /// k_ψ (Eq. 21). Paper: 255.
    #[serde(default = "d_k_angle")]
    pub k_psi: f64,
    /// k_q (Eq. 27). Paper: 42.5.
    #[serde(default = "d_k_rate")]
    pub k_q: f64,
    /// k_r (Eq. 28). Paper: 42.5.
    #[serde(default = "d_k_rate")]
    pub k_r: f64,
    /// c: the range kept to the leader [m] (Eq. 9). Paper: 3.
    #[serde(default = "d_c")]
    pub c_m: f64,
    /// γ_R (Eq. 13). Paper: 50.
    #[serde(rename = "gamma_R", default = "d_gamma_range")]
    pub gamma_range: f64,
    /// γ_u. Paper: 500.
    #[serde(default = "d_gamma_u")]
    pub gamma_u: f64,
    /// γ_θ. Paper: 125.
    #[serde(default = "d_gamma_angle")]
    pub gamma_theta: f64,
    /// γ_ψ. Paper: 125.
    #[serde(default = "d_gamma_angle")]
    pub gamma_psi: f64,
    /// γ_γ: weight of the obstacle potential (Eq. 15). Paper: 0.015.
    #[serde(default = "d_gamma_gamma")]
    pub gamma_gamma: f64,
    /// γ_q (Eq. 25). Paper: 10.
    #[serde(default = "d_gamma_rate")]
    pub gamma_q: f64,
    /// γ_r (Eq. 25). Paper: 10.
    #[serde(default = "d_gamma_rate")]
    pub gamma_r: f64,
}

fn d_k_range() -> f64 {
    1.7
}
fn d_k_u() -> f64 {
    425.0
}
fn d_k_angle() -> f64 {
    255.0
}
fn d_k_rate() -> f64 {
    42.5
}
fn d_c() -> f64 {
    3.0
}
fn d_gamma_range() -> f64 {
    50.0
}
fn d_gamma_u() -> f64 {
    500.0
}
fn d_gamma_angle() -> f64 {
    125.0
}
fn d_gamma_gamma() -> f64 {
    0.015
}
fn d_gamma_rate() -> f64 {
    10.0
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            k_range: d_k_range(),
            k_u: d_k_u(),
            k_theta: d_k_angle(),
            k_psi: d_k_angle(),
            k_q: d_k_rate(),
            k_r: d_k_rate(),
            c_m: d_c(),
            gamma_range: d_gamma_range(),
            gamma_u: d_gamma_u(),
            gamma_theta: d_gamma_angle(),
            gamma_psi: d_gamma_angle(),
            gamma_gamma: d_gamma_gamma(),
            gamma_q: d_gamma_rate(),
            gamma_r: d_gamma_rate(),
        }
    }
}

impl Gains {
    /// The gains scheduled for factor s: every closed-loop rate × s, every coupling × s²
    /// (k_R s, k_u/s, γ_u/s², k_θ s, k_ψ s, k_q/s, k_r/s, γ_q/s², γ_r/s²; γ_R, γ_θ, γ_ψ, γ_γ
    /// and c unchanged). s = 1 is exactly the paper.
    pub fn scaled(&self, s: f64) -> Self {
        Self {
            k_range: self.k_range * s,
            k_u: self.k_u / s,
            gamma_u: self.gamma_u / (s * s),
            k_theta: self.k_theta * s,
            k_psi: self.k_psi * s,
            k_q: self.k_q / s,
            k_r: self.k_r / s,
            gamma_q: self.gamma_q / (s * s),
            gamma_r: self.gamma_r / (s * s),
            ..*self
        }
    }

    /// λ of Eq. (30): min{2k_R, 2k_u/γ_u, 2k_θ/γ_θ, 2k_ψ/γ_ψ, 2k_q/γ_q, 2k_r/γ_r} [1/s].
    pub fn lambda(&self) -> f64 {
        [
            2.0 * self.k_range,
            2.0 * self.k_u / self.gamma_u,
            2.0 * self.k_theta / self.gamma_theta,
            2.0 * self.k_psi / self.gamma_psi,
            2.0 * self.k_q / self.gamma_q,
            2.0 * self.k_r / self.gamma_r,
        ]
        .into_iter()
        .fold(f64::INFINITY, f64::min)
    }
}

/// The leader's motion as the surface vessel sends it: position, exact velocity and
/// acceleration, and the spherical (u_ld, θ_ld, ψ_ld) with their rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderMotion {
    /// P_d [m].
    pub position: Vector3<f64>,
    /// Ṗ_d [m/s].
    pub velocity: Vector3<f64>,
    /// P̈_d [m/s²].
    pub acceleration: Vector3<f64>,
    /// u_ld [m/s].
    pub u: f64,
    /// θ_ld [rad].
    pub theta: f64,
    /// ψ_ld [rad], unwrapped.
    pub psi: f64,
    /// θ̇_ld [rad/s].
    pub theta_dot: f64,
    /// ψ̇_ld [rad/s].
    pub psi_dot: f64,
}

/// Everything one evaluation of Step 1 (and the Step 2 feedback terms) gives at time t.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawEval {
    /// Thrust after the thrust limit [N] (Eq. 19).
    pub thrust_n: f64,
    /// Thrust Eq. (19) asks for, before the limit [N].
    pub thrust_wanted_n: f64,
    /// α_q [rad/s] (Eq. 20).
    pub alpha_q: f64,
    /// r_ref = α_r cos θ [rad/s] (Eq. 21 with misprint fix 2).
    pub r_ref: f64,
    /// f_q, f_r: q̇ and ṙ with the fins at zero (and the applied thrust) [rad/s²].
    pub f_q: f64,
    /// See `f_q`.
    pub f_r: f64,
    /// γ_q⁻¹ (k_q e_q + γ_θ θ_le) [rad/s²] (Eq. 27's feedback).
    pub g_q: f64,
    /// γ_r⁻¹ (k_r e_r + γ_ψ sec θ ψ_le) [rad/s²] (Eq. 28's feedback, fixed).
    pub g_r: f64,
    /// u^D after clamp and Assumption 3 [m/s].
    pub u_d: f64,
    /// Whether the u^D clamp is active.
    pub u_d_clamped: bool,
    /// r_e [m].
    pub r_e: f64,
    /// r_e − c [m].
    pub range_error: f64,
    /// u_l, θ_l, ψ_l (Eq. 3).
    pub u_l: f64,
    /// See `u_l`.
    pub theta_l: f64,
    /// See `u_l`.
    pub psi_l: f64,
    /// u_le [m/s].
    pub u_le: f64,
    /// θ_le [rad].
    pub theta_le: f64,
    /// ψ_le [rad], wrapped.
    pub psi_le: f64,
    /// e_q [rad/s].
    pub e_q: f64,
    /// e_r [rad/s].
    pub e_r: f64,
    /// This vehicle's V₂ (Eq. 25), including γ_γ Σ f_p.
    pub v2: f64,
    /// Σ_q f_p(r_qe) over the known obstacles.
    pub potential_sum: f64,
}

/// ψ wrapped to (−π, π].
pub fn wrap_angle(x: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let y = (x + PI).rem_euclid(TAU) - PI;
    if y == -PI { PI } else { y }
}

/// sin(x)/x given sin(x): 1 at 0.
fn sinc_of(x: f64, sin_x: f64) -> f64 {
    if x.abs() < 1e-4 { 1.0 - x * x / 6.0 } else { sin_x / x }
}

/// Floor of ρ_e = ‖(x_e, y_e)‖ (leader straight above or below) and of r_e [m].
const RANGE_FLOOR_M: f64 = 1e-6;

/// The controller's per-step configuration: gains already scheduled.
#[derive(Debug, Clone, Copy)]
pub struct LawConfig<'a> {
    /// Scheduled gains.
    pub gains: Gains,
    /// Mode.
    pub mode: Mode,
    /// The potential.
    pub potential: &'a Potential,
    /// u^D clamp [m/s] (−∞/+∞ when off).
    pub u_min: f64,
    /// See `u_min`.
    pub u_max: f64,
    /// Assumption 3 in force: u^D = 0.
    pub trapped: bool,
}

/// Evaluates Eqs. (3)–(9), (19)–(21) and the Step 2 feedback terms for one vehicle.
/// `obstacle_points` are the closest points P_iq of the obstacles in Ω_i.
/// `trig` holds the sines and cosines of the state's Euler angles (shared with the caller's
/// sonar and with the drift).
///
/// `nu_r`: the vehicle's velocity through the water as the controller knows it, in a current
/// (`None`: still water, ν_r = ν). `state.nu` is always the velocity over ground.
pub fn evaluate(
    cfg: &LawConfig<'_>,
    plant: &Plant,
    state: &VehicleState,
    trig: &EulerTrig,
    leader: &LeaderMotion,
    obstacle_points: &[Vector3<f64>],
    nu_r: Option<&Vector6<f64>>,
) -> LawEval {
    let g = &cfg.gains;
    let (eta, nu) = (&state.eta, &state.nu);
    let (theta, psi) = (eta[4], eta[5]);
    let c_theta = trig.theta().1;
    let (u, v, w) = (nu[0], nu[1], nu[2]);
    let (q, r) = (nu[4], nu[5]);
    let p = Vector3::new(eta[0], eta[1], eta[2]);
    let p_dot = trig.rotation() * Vector3::new(u, v, w);

    // Eqs. (5), (7) and their exact derivatives (`docs/controller.md`, "Derivatives").
    let e = leader.position - p;
    let e_dot = leader.velocity - p_dot;
    let r_e = e.norm().max(RANGE_FLOOR_M);
    let rho_e = e.x.hypot(e.y).max(RANGE_FLOOR_M);
    let theta_b = (-e.z).atan2(rho_e);
    let psi_b = e.y.atan2(e.x);
    let r_e_dot = e.dot(&e_dot) / r_e;
    let rho_e_dot = (e.x * e_dot.x + e.y * e_dot.y) / rho_e;
    let theta_b_dot = -(e_dot.z * rho_e - e.z * rho_e_dot) / (r_e * r_e);
    let psi_b_dot = (e.x * e_dot.y - e.y * e_dot.x) / (rho_e * rho_e);

    // Eq. (3): the spherical coordinates of the vehicle's own velocity.
    let h = u.hypot(v);
    let u_l = (h * h + w * w).sqrt();
    let theta_a = -w.atan2(h);
    let psi_a = v.atan2(u);
    let theta_l = theta + theta_a;
    let psi_l = psi + psi_a;

    let (theta_d, psi_d, theta_d_dot, psi_d_dot) = match cfg.mode {
        Mode::PathFollowing => (theta_b, psi_b, theta_b_dot, psi_b_dot),
        Mode::PathTracking => (leader.theta, leader.psi, leader.theta_dot, leader.psi_dot),
    };
    let theta_le = theta_d - theta_l;
    let psi_le = wrap_angle(psi_d - psi_l);

    // Eqs. (8)–(9): u_ld A = Ṗ_d·e/r_e; u̇^D from the exact leader acceleration.
    let range_error = r_e - g.c_m;
    let u_ld_a = leader.velocity.dot(&e) / r_e;
    let u_ld_a_dot =
        (leader.acceleration.dot(&e) + leader.velocity.dot(&e_dot)) / r_e - u_ld_a * r_e_dot / r_e;
    let u_d_raw = u_ld_a + g.k_range * range_error;
    let u_d_dot_raw = u_ld_a_dot + g.k_range * r_e_dot;
    let (u_d, u_d_dot, u_d_clamped) = if cfg.trapped {
        (0.0, 0.0, false)
    } else if u_d_raw < cfg.u_min {
        (cfg.u_min, 0.0, true)
    } else if u_d_raw > cfg.u_max {
        (cfg.u_max, 0.0, true)
    } else {
        (u_d_raw, u_d_dot_raw, false)
    };
    let u_le = u_d - u_l;

    // Eq. (17): the potential's gradient vector A over the known obstacles.
    let mut a_vec = Vector3::zeros();
    let mut potential_sum = 0.0;
    for pq in obstacle_points {
        let d = pq - p;
        let r_q = d.norm().max(RANGE_FLOOR_M);
        if r_q < cfg.potential.reach_m() {
            a_vec += d * (cfg.potential.gradient(r_q) / r_q);
            potential_sum += cfg.potential.value(r_q);
        }
    }

    // Λ_u, Λ_θ, Λ_ψ of Eq. (18), with (θ^D + θ_l)/2 := θ^D − θ_le/2 and likewise for ψ.
    let gg = g.gamma_gamma;
    // In path following the desired angles are the line of sight's: their trig is exact from e.
    let ((s_td, c_td), (s_pd, c_pd)) = match cfg.mode {
        Mode::PathFollowing => ((-e.z / r_e, rho_e / r_e), (e.y / rho_e, e.x / rho_e)),
        Mode::PathTracking => (theta_d.sin_cos(), psi_d.sin_cos()),
    };
    let c_theta_b = rho_e / r_e;
    let lambda_u = g.gamma_range * range_error
        + gg * (a_vec.x * c_td * c_pd + a_vec.y * c_td * s_pd - a_vec.z * s_td);
    let (s_half_t, c_half_t) = (theta_d - 0.5 * theta_le).sin_cos();
    let sin_half_theta_le = (0.5 * theta_le).sin();
    let lambda_theta = sinc_of(0.5 * theta_le, sin_half_theta_le)
        * u_l
        * (g.gamma_range * range_error * sin_half_theta_le
            - gg * (a_vec.x * c_pd * s_half_t + a_vec.z * c_half_t + a_vec.y * s_pd * s_half_t));
    let (s_half_p, c_half_p) = (psi_d - 0.5 * psi_le).sin_cos();
    let c_theta_l = theta_l.cos();
    let sin_half_psi_le = (0.5 * psi_le).sin();
    let lambda_psi = sinc_of(0.5 * psi_le, sin_half_psi_le)
        * u_l
        * (g.gamma_range * range_error * c_theta_l * c_theta_b * sin_half_psi_le
            - gg * c_theta_l * (a_vec.x * s_half_p - a_vec.y * c_half_p));

    // Eq. (19): thrust. f_ul = (u f_u + v f_v + w f_w)/u_l (misprint fix 4); the input gain
    // is b_u cos θ_a cos ψ_a = b_u u/u_l.
    let drift0 = match nu_r {
        None => plant.drift_without_thrust_trig(state, trig),
        Some(nu_r) => ground_drift_in_current(plant, state, trig, nu_r),
    };
    let u_l_safe = u_l.max(RANGE_FLOOR_M);
    let f_ul = (u * drift0[0] + v * drift0[1] + w * drift0[2]) / u_l_safe;
    let b_ul = plant.b_u() * u / u_l_safe;
    let thrust_wanted = (u_d_dot - f_ul + (g.k_u * u_le + lambda_u) / g.gamma_u) / b_ul;
    let t_max = plant.model.thrust_max_n;
    let thrust_n = if thrust_wanted.is_finite() { thrust_wanted.clamp(-t_max, t_max) } else { 0.0 };

    // θ̇_a, ψ̇_a need u̇, v̇, ẇ: the model with the applied thrust and the fins at zero (fin
    // lift fed back through θ̇_a would close a positive loop; `docs/controller.md`, "Derivatives").
    let nu_dot = drift0 + plant.thrust_column() * thrust_n;
    let (u_dot, v_dot, w_dot) = (nu_dot[0], nu_dot[1], nu_dot[2]);
    let h_safe = h.max(RANGE_FLOOR_M);
    let h_dot = (u * u_dot + v * v_dot) / h_safe;
    let theta_a_dot = -(h * w_dot - w * h_dot) / (u_l_safe * u_l_safe);
    let psi_a_dot = (u * v_dot - v * u_dot) / (h_safe * h_safe);

    // Eqs. (20), (21), then r_ref = α_r cos θ (fix 2).
    let alpha_q = theta_d_dot - theta_a_dot + (g.k_theta * theta_le + lambda_theta) / g.gamma_theta;
    let alpha_r = psi_d_dot - psi_a_dot + (g.k_psi * psi_le + lambda_psi) / g.gamma_psi;
    let r_ref = alpha_r * c_theta;
    let e_q = alpha_q - q;
    let e_r = r_ref - r;
    // Feedback parts of Eqs. (27) and (28) (fix 2: γ_ψ sec θ ψ_le).
    let g_q = (g.k_q * e_q + g.gamma_theta * theta_le) / g.gamma_q;
    let g_r = (g.k_r * e_r + g.gamma_psi * psi_le / c_theta) / g.gamma_r;

    // Eq. (25), this vehicle's share.
    let v2 = 0.5
        * (g.gamma_range * range_error * range_error
            + g.gamma_u * u_le * u_le
            + g.gamma_theta * theta_le * theta_le
            + g.gamma_psi * psi_le * psi_le
            + g.gamma_q * e_q * e_q
            + g.gamma_r * e_r * e_r)
        + gg * potential_sum;

    LawEval {
        thrust_n,
        thrust_wanted_n: if thrust_wanted.is_finite() { thrust_wanted } else { 0.0 },
        alpha_q,
        r_ref,
        f_q: nu_dot[4],
        f_r: nu_dot[5],
        g_q,
        g_r,
        u_d,
        u_d_clamped,
        r_e,
        range_error,
        u_l,
        theta_l,
        psi_l,
        u_le,
        theta_le,
        psi_le,
        e_q,
        e_r,
        v2,
        potential_sum,
    }
}

/// In a current: d/dt of the velocity over ground ν = ν_r + [v_c^b; 0] with the fins and the
/// thrust at zero, where the forces act on ν_r. For v_c constant in NED, v_c^b = Rᵀ v_c turns
/// with the body, d/dt v_c^b = −ω × v_c^b, so v̇ = v̇_r − ω × v_c^b and ω̇ = ω̇_r; v_c^b is
/// read off as v − v_r (the current is irrotational: ω_r = ω). The thrust and fin columns are
/// unchanged (they act on ν̇_r = ν̇ + ω × v_c^b alike). `docs/currents.md`.
fn ground_drift_in_current(
    plant: &Plant,
    state: &VehicleState,
    trig: &EulerTrig,
    nu_r: &Vector6<f64>,
) -> Vector6<f64> {
    let through_water = VehicleState { eta: state.eta, nu: *nu_r };
    let mut d = plant.drift_without_thrust_trig(&through_water, trig);
    let nu = &state.nu;
    let v_c_body = Vector3::new(nu[0] - nu_r[0], nu[1] - nu_r[1], nu[2] - nu_r[2]);
    let omega = Vector3::new(nu[3], nu[4], nu[5]);
    let turn = omega.cross(&v_c_body);
    for k in 0..3 {
        d[k] -= turn[k];
    }
    d
}

/// Eqs. (27), (28): the fin angles that give q̇ = α̇_q + g_q and ṙ = ṙ_ref + g_r, before the fin
/// limit: b_q(u) δs = α̇_q − f_q + g_q, b_r(u) δr = ṙ_ref − f_r + g_r. The fins' lift goes with
/// the speed through the water: `u_r_mps` (ν's surge in still water).
pub fn fin_command(
    plant: &Plant,
    u_r_mps: f64,
    eval: &LawEval,
    alpha_q_dot: f64,
    r_ref_dot: f64,
) -> Actuators {
    let (b_q, b_r) = plant.fin_gains(u_r_mps);
    Actuators {
        thrust_n: eval.thrust_wanted_n,
        stern_rad: finite_or_zero((alpha_q_dot - eval.f_q + eval.g_q) / b_q),
        rudder_rad: finite_or_zero((r_ref_dot - eval.f_r + eval.g_r) / b_r),
    }
}

/// A fin command that is not a finite number (b → 0 as u → 0) is replaced by 0: the
/// divergence check then reports the vehicle, not a NaN.
fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_lambda_is_1_7() {
        assert!((Gains::default().lambda() - 1.7).abs() < 1e-12);
        assert!((Gains::default().scaled(0.5).lambda() - 0.85).abs() < 1e-12);
    }

    #[test]
    fn schedule_scales_rates_by_s_and_couplings_by_s_squared() {
        let g = Gains::default().scaled(0.5);
        assert_eq!(g.k_range, 0.85);
        assert_eq!(g.k_u, 850.0);
        assert_eq!(g.gamma_u, 2000.0);
        assert_eq!(g.gamma_q, 40.0);
        assert_eq!(g.k_q, 85.0);
        assert_eq!(g.gamma_theta, 125.0);
        assert_eq!(g.c_m, 3.0);
        assert_eq!(Gains::default().scaled(1.0), Gains::default());
    }

    /// The ground-velocity derivative in a current against a central difference of
    /// ν(t) = ν_r(t) + [Rᵀ(t) v_c; 0] along the plant's own motion through the water (fins and
    /// thrust at zero), on a turning, pitching, rolling state: the −ω × v_c^b term is what
    /// makes them agree (without it they differ by |ω| |v_c| ≈ 0.05 m/s²).
    #[test]
    fn the_ground_drift_in_a_current_is_the_derivative_of_the_ground_velocity() {
        use crate::sim::model::{PlantKind, VehicleModel, VehicleParams};
        let plant =
            Plant::new(VehicleModel::new(VehicleParams::remus100()).unwrap(), PlantKind::SixDof);
        let v_c = Vector3::new(0.2, -0.3, 0.05);
        let eta = Vector6::new(3.0, -2.0, 10.0, 0.1, -0.2, 0.7);
        let nu_r = Vector6::new(1.4, 0.1, -0.05, 0.02, 0.08, -0.15);
        let ground = |eta: &Vector6<f64>, nu_r: &Vector6<f64>| {
            let c_b = EulerTrig::of(eta).rotation().transpose() * v_c;
            let mut nu = *nu_r;
            for k in 0..3 {
                nu[k] += c_b[k];
            }
            nu
        };
        let still = Actuators::default();
        let h = 1e-5;
        let moved = |sign: f64| {
            let x = plant.state_dot(&VehicleState { eta, nu: nu_r }, &still);
            // η̇ = J(η) ν_r + [v_c; 0]: only the attitude matters for Rᵀ, and it moves with ω.
            (eta + x.eta * (sign * h), nu_r + x.nu * (sign * h))
        };
        let ((ep, np), (em, nm)) = (moved(1.0), moved(-1.0));
        let numeric = (ground(&ep, &np) - ground(&em, &nm)) / (2.0 * h);
        let state = VehicleState { eta, nu: ground(&eta, &nu_r) };
        let trig = EulerTrig::of(&eta);
        let exact = ground_drift_in_current(&plant, &state, &trig, &nu_r);
        assert!((exact - numeric).amax() < 1e-8, "{exact} vs {numeric}");
        let naive = plant.drift_without_thrust_trig(&VehicleState { eta, nu: nu_r }, &trig);
        assert!((naive - numeric).amax() > 1e-2, "the rotation term matters here");
    }

    #[test]
    fn wrap_angle_is_in_minus_pi_to_pi() {
        use std::f64::consts::PI;
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!((wrap_angle(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-12);
    }
}
