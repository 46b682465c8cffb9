//! A speed / depth / pitch / heading / yaw-rate autopilot for the REMUS 100 on the 6-DOF model:
//! successive-loop closure of PID loops with gains scheduled on speed (`docs/autopilot.md`).
//!
//! | symbol | meaning | unit | frame |
//! |---|---|---|---|
//! | u, U_c | surge speed, its set-point | m/s | body |
//! | z, z_c | depth, its set-point | m | NED (down) |
//! | θ, θ_c, θ_f | pitch, its command, its filtered reference | rad | Euler z-y-x |
//! | ψ, ψ_c | heading, its set-point (the error is wrapped, ψ itself never) | rad | Euler z-y-x |
//! | θ̇ = q cos φ − r sin φ | pitch rate | rad/s | Euler |
//! | ρ = ψ̇ cos θ = q sin φ + r cos φ | turn rate in the pitched frame | rad/s | |
//! | b_q(u), b_r(u), b_p(u) | q̇ per rad of stern plane; ṙ, ṗ per rad of rudder (`Plant::fin_columns`) | rad/s² per rad | body |
//! | a_θ, a_ρ | the angular accelerations the inner loops ask for | rad/s² | |
//!
//! Loops (each in `docs/autopilot.md` with its equation):
//! - speed: X_prop = −X_u|u| U_c|U_c| + (W − B) sin θ + K_p(U_c) e_u + K_i ∫e_u, clamped, with
//!   conditional integration;
//! - depth (outer): θ_c = −sat(k_z e_z + k_zi ∫e_z, θ_max), e_z = z_c − z;
//! - pitch (inner): a_θ = θ̈_f − ω_θ²(θ − θ_f) − 2ζ_θ ω_θ (θ̇ − θ̇_f) − λ_θ ω_θ³ ∫(θ − θ_f),
//!   ω_θ = c_θ u, θ_f a rate-limited, critically damped reference model of θ_c;
//! - heading (outer): ρ_c = sat(c_ψ u wrap(ψ_c − ψ), ρ_max(u)) cos θ;
//! - yaw rate (inner): a_ρ = ρ̇_f − ω_ρ (ρ − ρ_f) − λ_ρ ω_ρ² ∫(ρ − ρ_f),
//!   ω_ρ = min(c_ρ u, ω_ρ,max), ρ_f a first-order filter of ρ_c;
//! - allocation: (a_θ, a_ρ) rotated by the roll angle into (q̇, ṙ); the stern plane cancels
//!   the plant's pitch drift f_q, δs = (q̇ − f_q)/b_q(u), δr = ṙ/b_r(u) − d_φ p/b_p(u) (the
//!   rudder also damps roll); both clamped to `max_fin_deg`, low-passed and rate-limited.
//!
//! Pure: no I/O, no clock; the same inputs give the same bits.

use super::wrap_angle;
use crate::sim::model::{Actuators, Plant, VehicleState};
use serde::{Deserialize, Serialize};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// Speed set-points accepted by [`check_setpoint`] [m/s]: REMUS 100 flies up to about 2.5 m/s
/// at sea; the model and the formation presets go to 3 m/s.
pub const SPEED_RANGE_MPS: (f64, f64) = (0.0, 3.0);
/// Depth set-points accepted [m]: the surface to the REMUS 100's 100 m rating.
pub const DEPTH_RANGE_M: (f64, f64) = (0.0, 100.0);
/// Pitch set-points accepted [rad]: ±30°.
pub const PITCH_RANGE_RAD: (f64, f64) = (-30.0 * DEG, 30.0 * DEG);
/// Yaw-rate (ψ̇) set-points accepted [rad/s]: ±20°/s, about twice the turn rate the model
/// reaches with 10° of rudder at 1.5 m/s.
pub const YAW_RATE_RANGE_RADPS: (f64, f64) = (-20.0 * DEG, 20.0 * DEG);

/// Vertical set-point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Vertical {
    /// Depth z [m, positive down].
    DepthM(f64),
    /// Pitch θ [rad, positive nose up].
    PitchRad(f64),
}

/// Lateral set-point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lateral {
    /// Heading ψ [rad]; any finite angle (the error is wrapped to (−π, π]).
    HeadingRad(f64),
    /// Heading rate ψ̇ [rad/s], positive turns to starboard (ψ grows).
    YawRateRadps(f64),
}

/// What the autopilot flies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Surge speed [m/s].
    pub speed_mps: f64,
    /// Depth or pitch.
    pub vertical: Vertical,
    /// Heading or yaw rate.
    pub lateral: Lateral,
}

/// Checks an external set-point: every value finite and within its range (`SPEED_RANGE_MPS`,
/// `DEPTH_RANGE_M`, `PITCH_RANGE_RAD`, `YAW_RATE_RANGE_RADPS`; a heading only finite). The error
/// names the field in the protocol's terms (`speed_mps`, `depth_m`, `pitch_rad`, `heading_rad`,
/// `yaw_rate_radps`).
pub fn check_setpoint(sp: &Setpoint) -> Result<(), (&'static str, String)> {
    check_range("speed_mps", sp.speed_mps, SPEED_RANGE_MPS, "m/s")?;
    match sp.vertical {
        Vertical::DepthM(z) => check_range("depth_m", z, DEPTH_RANGE_M, "m")?,
        Vertical::PitchRad(t) => check_range("pitch_rad", t, PITCH_RANGE_RAD, "rad")?,
    }
    match sp.lateral {
        Lateral::HeadingRad(h) if !h.is_finite() => {
            return Err(("heading_rad", format!("must be a finite number, got {h}")));
        }
        Lateral::HeadingRad(_) => {}
        Lateral::YawRateRadps(r) => {
            check_range("yaw_rate_radps", r, YAW_RATE_RANGE_RADPS, "rad/s")?
        }
    }
    Ok(())
}

fn check_range(
    field: &'static str,
    x: f64,
    (lo, hi): (f64, f64),
    unit: &str,
) -> Result<(), (&'static str, String)> {
    if !x.is_finite() {
        return Err((field, format!("must be a finite number, got {x}")));
    }
    if !(lo..=hi).contains(&x) {
        return Err((field, format!("{x} {unit} is outside [{lo:.4}, {hi:.4}] {unit}")));
    }
    Ok(())
}

/// Gains and limits: the `control.autopilot` object of a scenario. Degrees in the document,
/// radians inside ([`Autopilot::new`] converts). Bandwidths named `_per_m` are multiplied by the
/// surge speed: ω = c·u [1/s], so the loops keep their shape in distance travelled (the fin
/// forces, the hull's lift and its damping all go as u²). Defaults: `docs/autopilot.md`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutopilotGains {
    /// ω_u: natural frequency of the speed loop [rad/s]. Default 0.4.
    #[serde(default = "d_speed_bandwidth")]
    pub speed_bandwidth_radps: f64,
    /// ζ_u: damping ratio of the speed loop. Default 1.0.
    #[serde(default = "d_one")]
    pub speed_damping: f64,
    /// Largest thrust the autopilot asks for [N]. Default 20 (the steady thrust of 3 m/s is
    /// 14.6 N; above ~42 N the propeller torque overcomes the roll restoring moment).
    #[serde(default = "d_thrust_max")]
    pub thrust_max_n: f64,
    /// Smallest thrust the autopilot asks for [N], ≤ 0. Default 0: the speed loop slows the
    /// vehicle by drag, never by reversing the propeller; a negative value allows braking.
    #[serde(default)]
    pub thrust_min_n: f64,
    /// k_z: pitch command per metre of depth error [deg/m]. Default 5.
    #[serde(default = "d_depth_kp")]
    pub depth_kp_deg_per_m: f64,
    /// k_zi: pitch command per metre-second of integrated depth error [deg/(m s)]. Default 0.2.
    #[serde(default = "d_depth_ki")]
    pub depth_ki_deg_per_m_s: f64,
    /// Depth error within which the depth integrator runs [m]. Default 2.
    #[serde(default = "d_depth_band")]
    pub depth_integral_band_m: f64,
    /// θ_max: largest pitch the depth loop commands [deg], at most 30. Default 20.
    #[serde(default = "d_max_pitch")]
    pub max_pitch_deg: f64,
    /// Largest rate of the filtered pitch reference [deg/s]. Default 6.
    #[serde(default = "d_max_pitch_rate")]
    pub max_pitch_rate_dps: f64,
    /// c_θ: pitch-loop natural frequency per m/s of surge, ω_θ = c_θ u [1/m]. Default 0.8.
    #[serde(default = "d_pitch_bw")]
    pub pitch_bandwidth_per_m: f64,
    /// ζ_θ: pitch-loop damping ratio. Default 0.9.
    #[serde(default = "d_pitch_damping")]
    pub pitch_damping: f64,
    /// λ_θ: pitch integral gain as a fraction of ω_θ (integral gain λ_θ ω_θ³). Default 0.2.
    #[serde(default = "d_pitch_integral")]
    pub pitch_integral_ratio: f64,
    /// c_ψ: heading-loop bandwidth per m/s of surge, ω_ψ = c_ψ u [1/m]. Default 0.25.
    #[serde(default = "d_heading_bw")]
    pub heading_bandwidth_per_m: f64,
    /// Largest turn rate the heading loop commands [deg/s]. Default 10.
    #[serde(default = "d_max_yaw_rate")]
    pub max_yaw_rate_dps: f64,
    /// Smallest turn radius the heading loop commands [m]: ρ_max = min(max_yaw_rate, u/R).
    /// Default 8.
    #[serde(default = "d_min_turn_radius")]
    pub min_turn_radius_m: f64,
    /// c_ρ: yaw-rate-loop bandwidth per m/s of surge, ω_ρ = c_ρ u [1/m]. Default 2.0.
    #[serde(default = "d_yaw_rate_bw")]
    pub yaw_rate_bandwidth_per_m: f64,
    /// Upper bound of ω_ρ [rad/s], below the roll natural frequency (≈ 4.9 rad/s for REMUS) so
    /// that the yaw-rate loop does not couple with the roll mode at high speed. Default 4.
    #[serde(default = "d_yaw_rate_bw_max")]
    pub yaw_rate_bandwidth_max_radps: f64,
    /// λ_ρ: yaw-rate integral gain as a fraction of ω_ρ (integral gain λ_ρ ω_ρ²). Default 0.3.
    #[serde(default = "d_yaw_rate_integral")]
    pub yaw_rate_integral_ratio: f64,
    /// Time constant of the turn-rate reference filter at 1 m/s [s], scaled by 1/u.
    /// Default 1.0.
    #[serde(default = "d_one")]
    pub yaw_rate_filter_s_at_1mps: f64,
    /// d_φ: roll damping the rudder adds [1/s] (ṗ = −d_φ p from the rudder's roll coupling;
    /// 0 disables it). Default 0.3.
    #[serde(default = "d_roll_damping")]
    pub roll_damping_per_s: f64,
    /// Fin-angle limit of the autopilot [deg]. Default 15.
    #[serde(default = "d_max_fin")]
    pub max_fin_deg: f64,
    /// Time constant of each fin command's low-pass filter [s]. Default 0.1.
    #[serde(default = "d_fin_tau")]
    pub fin_time_constant_s: f64,
    /// Largest fin rate [deg/s]. Default 30.
    #[serde(default = "d_fin_rate")]
    pub max_fin_rate_dps: f64,
    /// Speed below which the schedule stops scaling [m/s] (fins lose authority as u²).
    /// Default 0.5.
    #[serde(default = "d_min_schedule_speed")]
    pub min_schedule_speed_mps: f64,
}

fn d_speed_bandwidth() -> f64 {
    0.4
}
fn d_one() -> f64 {
    1.0
}
fn d_thrust_max() -> f64 {
    20.0
}
fn d_depth_kp() -> f64 {
    5.0
}
fn d_depth_ki() -> f64 {
    0.2
}
fn d_depth_band() -> f64 {
    2.0
}
fn d_max_pitch() -> f64 {
    20.0
}
fn d_max_pitch_rate() -> f64 {
    6.0
}
fn d_pitch_bw() -> f64 {
    0.8
}
fn d_pitch_damping() -> f64 {
    0.9
}
fn d_pitch_integral() -> f64 {
    0.2
}
fn d_heading_bw() -> f64 {
    0.25
}
fn d_max_yaw_rate() -> f64 {
    10.0
}
fn d_min_turn_radius() -> f64 {
    8.0
}
fn d_yaw_rate_bw() -> f64 {
    2.0
}
fn d_yaw_rate_bw_max() -> f64 {
    4.0
}
fn d_roll_damping() -> f64 {
    0.3
}
fn d_yaw_rate_integral() -> f64 {
    0.3
}
fn d_max_fin() -> f64 {
    15.0
}
fn d_fin_tau() -> f64 {
    0.1
}
fn d_fin_rate() -> f64 {
    30.0
}
fn d_min_schedule_speed() -> f64 {
    0.5
}

impl Default for AutopilotGains {
    fn default() -> Self {
        Self {
            speed_bandwidth_radps: d_speed_bandwidth(),
            speed_damping: d_one(),
            thrust_max_n: d_thrust_max(),
            thrust_min_n: 0.0,
            depth_kp_deg_per_m: d_depth_kp(),
            depth_ki_deg_per_m_s: d_depth_ki(),
            depth_integral_band_m: d_depth_band(),
            max_pitch_deg: d_max_pitch(),
            max_pitch_rate_dps: d_max_pitch_rate(),
            pitch_bandwidth_per_m: d_pitch_bw(),
            pitch_damping: d_pitch_damping(),
            pitch_integral_ratio: d_pitch_integral(),
            heading_bandwidth_per_m: d_heading_bw(),
            max_yaw_rate_dps: d_max_yaw_rate(),
            min_turn_radius_m: d_min_turn_radius(),
            yaw_rate_bandwidth_per_m: d_yaw_rate_bw(),
            yaw_rate_bandwidth_max_radps: d_yaw_rate_bw_max(),
            yaw_rate_integral_ratio: d_yaw_rate_integral(),
            yaw_rate_filter_s_at_1mps: d_one(),
            roll_damping_per_s: d_roll_damping(),
            max_fin_deg: d_max_fin(),
            fin_time_constant_s: d_fin_tau(),
            max_fin_rate_dps: d_fin_rate(),
            min_schedule_speed_mps: d_min_schedule_speed(),
        }
    }
}

impl AutopilotGains {
    /// Checks ranges; returns (field name, message) for every problem (empty: usable).
    pub fn problems(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut bad = |name: &str, msg: String| out.push((name.to_string(), msg));
        let positive = [
            ("speed_bandwidth_radps", self.speed_bandwidth_radps),
            ("speed_damping", self.speed_damping),
            ("thrust_max_n", self.thrust_max_n),
            ("depth_kp_deg_per_m", self.depth_kp_deg_per_m),
            ("max_pitch_rate_dps", self.max_pitch_rate_dps),
            ("pitch_bandwidth_per_m", self.pitch_bandwidth_per_m),
            ("pitch_damping", self.pitch_damping),
            ("heading_bandwidth_per_m", self.heading_bandwidth_per_m),
            ("max_yaw_rate_dps", self.max_yaw_rate_dps),
            ("min_turn_radius_m", self.min_turn_radius_m),
            ("yaw_rate_bandwidth_per_m", self.yaw_rate_bandwidth_per_m),
            ("yaw_rate_bandwidth_max_radps", self.yaw_rate_bandwidth_max_radps),
            ("yaw_rate_filter_s_at_1mps", self.yaw_rate_filter_s_at_1mps),
            ("fin_time_constant_s", self.fin_time_constant_s),
            ("max_fin_rate_dps", self.max_fin_rate_dps),
            ("min_schedule_speed_mps", self.min_schedule_speed_mps),
        ];
        for (name, x) in positive {
            if !(x.is_finite() && x > 0.0) {
                bad(name, format!("must be a positive finite number, got {x}"));
            }
        }
        let non_negative = [
            ("depth_ki_deg_per_m_s", self.depth_ki_deg_per_m_s),
            ("depth_integral_band_m", self.depth_integral_band_m),
            ("pitch_integral_ratio", self.pitch_integral_ratio),
            ("yaw_rate_integral_ratio", self.yaw_rate_integral_ratio),
            ("roll_damping_per_s", self.roll_damping_per_s),
        ];
        for (name, x) in non_negative {
            if !(x.is_finite() && x >= 0.0) {
                bad(name, format!("must be a finite number ≥ 0, got {x}"));
            }
        }
        if !(self.thrust_min_n.is_finite() && self.thrust_min_n <= 0.0) {
            bad("thrust_min_n", format!("must be a finite number ≤ 0, got {}", self.thrust_min_n));
        }
        let m = self.max_pitch_deg;
        if !(m.is_finite() && m > 0.0 && m <= 30.0) {
            bad("max_pitch_deg", format!("must be in (0, 30], got {m}"));
        }
        let f = self.max_fin_deg;
        if !(f.is_finite() && f > 0.0 && f <= 30.0) {
            bad("max_fin_deg", format!("must be in (0, 30], got {f}"));
        }
        out
    }
}

/// One vehicle's autopilot: its loop states (integrators, filtered references, fin filters).
#[derive(Debug, Clone)]
pub struct Autopilot {
    k: Internal,
    dt: f64,
    /// ∫e_u dt [m].
    speed_int: f64,
    /// ∫e_z dt [m s].
    depth_int: f64,
    /// Filtered pitch reference θ_f and its rate [rad, rad/s].
    theta_f: f64,
    theta_f_dot: f64,
    /// Integrated pitch-acceleration correction [rad/s²].
    pitch_int: f64,
    /// Filtered turn-rate reference ρ_f [rad/s].
    rho_f: f64,
    /// Integrated turn-acceleration correction [rad/s²].
    rho_int: f64,
    /// Fin commands after the filter [rad].
    stern: f64,
    rudder: f64,
    /// Whether the references have been seeded from the first state.
    started: bool,
}

/// The gains in radians and SI, with the discretisation constants.
#[derive(Debug, Clone, Copy)]
struct Internal {
    w_u: f64,
    zeta_u: f64,
    thrust_max: f64,
    thrust_min: f64,
    kz: f64,
    kzi: f64,
    z_band: f64,
    pitch_max: f64,
    pitch_rate_max: f64,
    c_theta: f64,
    zeta_theta: f64,
    lambda_theta: f64,
    c_psi: f64,
    yaw_rate_max: f64,
    turn_radius: f64,
    c_rho: f64,
    w_rho_max: f64,
    lambda_rho: f64,
    roll_damping: f64,
    rho_tau_1: f64,
    fin_max: f64,
    fin_alpha: f64,
    fin_step_max: f64,
    u_min: f64,
}

impl Autopilot {
    /// A fresh autopilot stepping by `dt_s`; the gains should have no [`AutopilotGains::problems`].
    pub fn new(gains: &AutopilotGains, dt_s: f64) -> Self {
        let g = gains;
        let k = Internal {
            w_u: g.speed_bandwidth_radps,
            zeta_u: g.speed_damping,
            thrust_max: g.thrust_max_n,
            thrust_min: g.thrust_min_n,
            kz: g.depth_kp_deg_per_m * DEG,
            kzi: g.depth_ki_deg_per_m_s * DEG,
            z_band: g.depth_integral_band_m,
            pitch_max: g.max_pitch_deg * DEG,
            pitch_rate_max: g.max_pitch_rate_dps * DEG,
            c_theta: g.pitch_bandwidth_per_m,
            zeta_theta: g.pitch_damping,
            lambda_theta: g.pitch_integral_ratio,
            c_psi: g.heading_bandwidth_per_m,
            yaw_rate_max: g.max_yaw_rate_dps * DEG,
            turn_radius: g.min_turn_radius_m,
            c_rho: g.yaw_rate_bandwidth_per_m,
            w_rho_max: g.yaw_rate_bandwidth_max_radps,
            lambda_rho: g.yaw_rate_integral_ratio,
            roll_damping: g.roll_damping_per_s,
            rho_tau_1: g.yaw_rate_filter_s_at_1mps,
            fin_max: g.max_fin_deg * DEG,
            fin_alpha: 1.0 - (-dt_s / g.fin_time_constant_s).exp(),
            fin_step_max: g.max_fin_rate_dps * DEG * dt_s,
            u_min: g.min_schedule_speed_mps,
        };
        Self {
            k,
            dt: dt_s,
            speed_int: 0.0,
            depth_int: 0.0,
            theta_f: 0.0,
            theta_f_dot: 0.0,
            pitch_int: 0.0,
            rho_f: 0.0,
            rho_int: 0.0,
            stern: 0.0,
            rudder: 0.0,
            started: false,
        }
    }

    /// The command for the next step [t, t + dt] (before the model's actuator limits; the fins
    /// within `max_fin_deg`, the thrust within [`thrust_min_n`, `thrust_max_n`]), advancing the
    /// loop states by dt. Call once per integration step with the current true state and the
    /// set-point in force.
    ///
    /// [`thrust_min_n`]: AutopilotGains::thrust_min_n
    /// [`thrust_max_n`]: AutopilotGains::thrust_max_n
    pub fn command(&mut self, plant: &Plant, state: &VehicleState, sp: &Setpoint) -> Actuators {
        let k = self.k;
        let dt = self.dt;
        let (z, phi, theta, psi) = (state.eta[2], state.eta[3], state.eta[4], state.eta[5]);
        let (u, q, r) = (state.nu[0], state.nu[4], state.nu[5]);
        let (sphi, cphi) = phi.sin_cos();
        let (stheta, ctheta) = theta.sin_cos();
        let theta_dot = q * cphi - r * sphi;
        let rho = q * sphi + r * cphi;
        let us = u.max(k.u_min);
        if !self.started {
            self.started = true;
            self.theta_f = theta;
            self.theta_f_dot = theta_dot;
            self.rho_f = rho;
        }

        // Speed: feed-forward for steady surge plus PI, scheduled on the set-point.
        let p = &plant.model.params;
        let m_u = 1.0 / plant.b_u();
        let uc = sp.speed_mps;
        let drag_slope = -2.0 * p.x_uu * uc.abs();
        let kp_u = (2.0 * k.zeta_u * k.w_u * m_u - drag_slope).max(0.0);
        let ki_u = k.w_u * k.w_u * m_u;
        let e_u = uc - u;
        let ff = -p.x_uu * uc * uc.abs() + (p.weight_n - p.buoyancy_n) * stheta;
        let raw = ff + kp_u * e_u + ki_u * self.speed_int;
        let thrust = raw.clamp(k.thrust_min, k.thrust_max);
        if thrust == raw || (raw > thrust) != (e_u > 0.0) {
            self.speed_int += e_u * dt;
        }

        // Vertical: depth → pitch command (outer), or the pitch set-point.
        let theta_c = match sp.vertical {
            Vertical::DepthM(zc) => {
                let e_z = zc - z;
                let raw = k.kz * e_z + k.kzi * self.depth_int;
                let sat = raw.clamp(-k.pitch_max, k.pitch_max);
                if e_z.abs() < k.z_band && (sat == raw || (raw > sat) != (e_z > 0.0)) {
                    self.depth_int += e_z * dt;
                }
                -sat
            }
            Vertical::PitchRad(t) => t.clamp(PITCH_RANGE_RAD.0, PITCH_RANGE_RAD.1),
        };

        // Pitch reference model: critically damped at ω_θ, rate-limited.
        let w_theta = k.c_theta * us;
        let w_ref = w_theta;
        let acc = w_ref * w_ref * (theta_c - self.theta_f) - 2.0 * w_ref * self.theta_f_dot;
        let rate_new = (self.theta_f_dot + acc * dt).clamp(-k.pitch_rate_max, k.pitch_rate_max);
        let theta_f_ddot = (rate_new - self.theta_f_dot) / dt;

        // Pitch (inner): PID with the measured rate as the derivative.
        let e_theta = theta - self.theta_f;
        let a_theta = theta_f_ddot
            - w_theta * w_theta * e_theta
            - 2.0 * k.zeta_theta * w_theta * (theta_dot - self.theta_f_dot)
            + self.pitch_int;

        // Lateral: heading → turn-rate command (outer), or the yaw-rate set-point.
        let rho_c = match sp.lateral {
            Lateral::HeadingRad(psi_c) => {
                let lim = k.yaw_rate_max.min(us / k.turn_radius);
                (k.c_psi * us * wrap_angle(psi_c - psi)).clamp(-lim, lim) * ctheta
            }
            Lateral::YawRateRadps(rc) => {
                rc.clamp(YAW_RATE_RANGE_RADPS.0, YAW_RATE_RANGE_RADPS.1) * ctheta
            }
        };
        let tau_rho = k.rho_tau_1 / us;
        let rho_f_dot = (rho_c - self.rho_f) / tau_rho;
        let w_rho = (k.c_rho * us).min(k.w_rho_max);
        let e_rho = rho - self.rho_f;
        let a_rho = rho_f_dot - w_rho * e_rho + self.rho_int;

        // Allocation: undo the roll, cancel the pitch drift, divide by the fin effectiveness.
        // q̇ without fins is the plant's whole drift under this step's thrust (Munk moment,
        // restoring moment, damping, coupling); ṙ gets no such term.
        let (col_s, col_r) = plant.fin_columns(us);
        let (b_q, b_r, b_p) = (col_s[4], col_r[5], col_r[3]);
        let q_dot_free = plant.drift(state, thrust)[4];
        let stern_raw = (cphi * a_theta + sphi * a_rho - q_dot_free) / b_q;
        let mut rudder_raw = (-sphi * a_theta + cphi * a_rho) / b_r;
        // Roll damping: the rudder's side force rolls the hull (through the CG below the CB),
        // ṗ = b_p δr; ask for ṗ = −d_φ p.
        if b_p.abs() > 1e-9 {
            rudder_raw -= k.roll_damping * state.nu[3] / b_p;
        }
        let stern_c = stern_raw.clamp(-k.fin_max, k.fin_max);
        let rudder_c = rudder_raw.clamp(-k.fin_max, k.fin_max);
        let saturated = stern_c != stern_raw || rudder_c != rudder_raw;

        // Integrators (frozen while a fin is at its limit) and reference filters.
        if !saturated {
            self.pitch_int -= k.lambda_theta * w_theta.powi(3) * e_theta * dt;
            self.rho_int -= k.lambda_rho * w_rho * w_rho * e_rho * dt;
        }
        self.theta_f += 0.5 * (self.theta_f_dot + rate_new) * dt;
        self.theta_f_dot = rate_new;
        self.rho_f += (rho_c - self.rho_f) * (1.0 - (-dt / tau_rho).exp());

        // Fin smoothing: first-order low-pass, rate-limited.
        let step = |out: f64, cmd: f64| {
            out + (k.fin_alpha * (cmd - out)).clamp(-k.fin_step_max, k.fin_step_max)
        };
        self.stern = step(self.stern, stern_c);
        self.rudder = step(self.rudder, rudder_c);

        Actuators { thrust_n: thrust, stern_rad: self.stern, rudder_rad: self.rudder }
    }
}
