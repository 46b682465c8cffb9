//! The water: a uniform, irrotational ocean current v_c (NED), constant or with a first-order
//! Gauss–Markov part, and the step of a vehicle through it in relative-velocity form.
//!
//! | symbol | meaning | unit | frame |
//! |---|---|---|---|
//! | v_c = v̄_c + x | current: mean + random part | m/s | NED |
//! | v_c^b = Rᵀ(Θ) v_c | the current in body axes | m/s | body |
//! | ν_r = ν − [v_c^b; 0] | velocity relative to the water | m/s, rad/s | body |
//! | T_c, σ_c | correlation time and stationary std of x, per axis | s, m/s | NED |
//! | D(t) = ∫₀ᵗ v_c dt | the water's displacement since t = 0 | m | NED |
//!
//! # The equations of motion in a current
//!
//! Fossen (2011), §8.3 (the 3-D irrotational current; §10.3 and its Property 10.1 in the 2nd
//! edition, 2021), and Fossen (2012) [Fossen2012]: rigid-body terms act on the velocity over
//! ground ν, hydrodynamic ones (added mass, damping, lift, fin lift ∝ u_r², the propeller) on
//! ν_r; hydrostatics depend on η alone:
//!
//! M_RB ν̇ + C_RB(ν) ν + M_A ν̇_r + C_A(ν_r) ν_r + D(ν_r) ν_r + g(η) = τ(ν_r),
//! η̇ = J(η) ν.
//!
//! For v_c constant in NED, v_c^b = Rᵀ v_c changes only because the body turns: with
//! Ṙ = R S(ω), d/dt v_c^b = Ṙᵀ v_c = −S(ω) Rᵀ v_c = −ω × v_c^b. Hence
//! v̇ + ω × v = (v̇_r − ω × v_c^b) + ω × (v_r + v_c^b) = v̇_r + ω × v_r, and ω̇ = ω̇_r. Prestero's
//! Newton–Euler rigid-body terms depend on the linear velocity only through v̇ + ω × v (also in
//! the moment equations, through r_g × (v̇ + ω × v)), so M_RB ν̇ + C_RB(ν) ν =
//! M_RB ν̇_r + C_RB(ν_r) ν_r (Fossen's Property 8.1 / 10.1). The whole model is then the
//! still-water model in ν_r:
//!
//! M ν̇_r = F(ν_r, η) + B(u_r) δ,  η̇ = J(η) ν_r + [v_c; 0],
//!
//! which is what [`step_in_current`] integrates: the unchanged RK4 step of the plant on
//! (η, ν_r), plus h v_c on the position (nothing in the right-hand side depends on the
//! position, and v_c is constant over the step, so RK4 of ṗ = R v_r + v_c is RK4 of
//! ṗ = R v_r plus exactly h v_c). Attitude and ν_r therefore evolve exactly as in still water
//! under the same commands; only the track drifts, by ∫ v_c dt.
//!
//! # The random part
//!
//! Per NED axis, ẋ = −x / T_c + w, w white, with stationary variance σ_c² (Fossen 2011, §8.3:
//! the first-order Gauss–Markov current, V̇_c + μ V_c = w, μ = 1/T_c). Exact discretisation over
//! one step h: x_{k+1} = φ x_k + σ_c √(1 − φ²) n_k, φ = e^{−h/T_c}, n_k ~ N(0, 1); x₀ ~ N(0, σ_c²)
//! (the process starts stationary). The current is held over each step (its value at the
//! step's start). Its change between steps leaves ν_r continuous and is not a force on the
//! vehicle: the term M_RB Rᵀ v̇_c that a changing current would add is balanced, for a neutrally
//! buoyant vehicle, by the Froude–Krylov force of the accelerating water (ρ∇ Rᵀ v̇_c), and the
//! added-mass part is neglected: the usual slowly-varying-current assumption (T_c of minutes;
//! the Gauss–Markov path is not differentiable anyway).
//!
//! [Fossen2012]: T. I. Fossen, "How to incorporate wind, waves and ocean currents in the marine
//! craft equations of motion", IFAC MCMC 2012, Genova.

use super::{CurrentSpec, Purpose, rng_stream, standard_normal3};
use crate::sim::model::{Actuators, EulerTrig, Plant, VehicleState};
use nalgebra::{Vector3, Vector6};
use rand_chacha::ChaCha8Rng;

/// The first-order Gauss–Markov part of the current, one process per NED axis.
#[derive(Debug, Clone)]
struct GaussMarkov {
    /// φ = e^{−h/T_c}.
    phi: f64,
    /// σ_c √(1 − φ²) per axis [m/s].
    gain_mps: [f64; 3],
    /// x_k [m/s].
    x_mps: [f64; 3],
    rng: ChaCha8Rng,
}

impl GaussMarkov {
    fn new(std_mps: [f64; 3], time_constant_s: f64, dt_s: f64, seed: u64) -> Self {
        let mut rng = rng_stream(seed, Purpose::Current, 0);
        let phi = (-dt_s / time_constant_s).exp();
        let root = (1.0 - phi * phi).sqrt();
        let n = standard_normal3(&mut rng);
        Self {
            phi,
            gain_mps: std_mps.map(|s| s * root),
            x_mps: [std_mps[0] * n[0], std_mps[1] * n[1], std_mps[2] * n[2]],
            rng,
        }
    }

    /// x_{k+1} = φ x_k + σ_c √(1 − φ²) n_k (exact discretisation).
    fn advance(&mut self) {
        let n = standard_normal3(&mut self.rng);
        for ((x, g), n) in self.x_mps.iter_mut().zip(&self.gain_mps).zip(n) {
            *x = self.phi * *x + g * n;
        }
    }
}

/// The water's current, the same for every vehicle.
#[derive(Debug, Clone)]
pub struct Current {
    /// Mean v̄_c [m/s], NED.
    mean_mps: Vector3<f64>,
    random: Option<GaussMarkov>,
    /// v_c at the present step [m/s], NED.
    velocity_mps: Vector3<f64>,
    /// D(t) = ∫₀ᵗ v_c dt [m], NED: how far the water has moved.
    displacement_m: Vector3<f64>,
}

impl Current {
    /// The current of `spec` at t = 0, for steps of `dt_s`, its random part from `seed`.
    pub(crate) fn new(spec: &CurrentSpec, dt_s: f64, seed: u64) -> Self {
        let mean_mps = Vector3::from(spec.mean_mps());
        let random = spec
            .random
            .as_ref()
            .map(|r| GaussMarkov::new(r.std_mps, r.time_constant_s, dt_s, seed));
        let mut current =
            Self { mean_mps, random, velocity_mps: mean_mps, displacement_m: Vector3::zeros() };
        current.update_velocity();
        current
    }

    /// v_c now [m/s], NED.
    pub fn velocity_mps(&self) -> Vector3<f64> {
        self.velocity_mps
    }

    /// D(t) = ∫₀ᵗ v_c dt [m], NED.
    pub fn displacement_m(&self) -> Vector3<f64> {
        self.displacement_m
    }

    /// Moves the water on by one step of `dt_s` (the current held over it), then draws the
    /// next value of the random part.
    pub(crate) fn advance(&mut self, dt_s: f64) {
        self.displacement_m += self.velocity_mps * dt_s;
        if let Some(gm) = &mut self.random {
            gm.advance();
            self.update_velocity();
        }
    }

    fn update_velocity(&mut self) {
        if let Some(gm) = &self.random {
            self.velocity_mps = self.mean_mps + Vector3::from(gm.x_mps);
        }
    }
}

/// ν = ν_r + [Rᵀ v_c; 0]: the velocity over ground of a vehicle with water-relative velocity
/// `nu_r` and attitude trig `trig`, in the current `v_c` (NED).
#[inline]
pub fn ground_velocity(nu_r: &Vector6<f64>, trig: &EulerTrig, v_c: &Vector3<f64>) -> Vector6<f64> {
    let c_b = trig.rotation().transpose() * v_c;
    let mut nu = *nu_r;
    nu[0] += c_b[0];
    nu[1] += c_b[1];
    nu[2] += c_b[2];
    nu
}

/// One RK4 step of `dt_s` through the current `v_c` (held over the step), with the
/// water-relative velocity `nu_r` as the state's velocity (module doc): returns the new
/// (η, ν_r) and the new attitude's trig. The caller forms ν over ground with
/// [`ground_velocity`] once it knows the current at the step's end.
#[inline]
pub fn step_in_current(
    plant: &Plant,
    eta: &Vector6<f64>,
    nu_r: &Vector6<f64>,
    trig: &EulerTrig,
    act: &Actuators,
    dt_s: f64,
    v_c: &Vector3<f64>,
) -> (VehicleState, EulerTrig) {
    let relative = VehicleState { eta: *eta, nu: *nu_r };
    let (mut next, trig) = plant.step_carrying(&relative, trig, act, dt_s);
    next.eta[0] += dt_s * v_c[0];
    next.eta[1] += dt_s * v_c[1];
    next.eta[2] += dt_s * v_c[2];
    (next, trig)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::disturbance::RandomCurrentSpec;
    use crate::sim::model::{PlantKind, VehicleModel, VehicleParams};

    /// The relative-velocity step agrees with integrating the ground-velocity form
    /// M_RB ν̇ + C_RB(ν)ν + (hydrodynamics at ν_r) directly: ν̇ = ν̇_r − [ω × v_c^b; 0] with
    /// ν̇_r = M⁻¹F(ν_r), η̇ = J(η)ν, over a short turning run (a check of the derivation in
    /// the module doc, independent of it: a different integrator state, so agreement is to
    /// RK4's truncation error).
    #[test]
    fn relative_form_matches_the_ground_velocity_form() {
        let plant =
            Plant::new(VehicleModel::new(VehicleParams::remus100()).unwrap(), PlantKind::SixDof);
        let act = Actuators { thrust_n: 3.86, stern_rad: 0.05, rudder_rad: 0.17 };
        let v_c = Vector3::new(0.4, -0.3, 0.05);
        let dt = 0.01;
        let eta0 = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.3);
        let nu_r0 = Vector6::new(1.5, 0.0, 0.0, 0.0, 0.0, 0.0);
        // Relative form.
        let (mut eta, mut nu_r, mut trig) = (eta0, nu_r0, EulerTrig::of(&eta0));
        // Ground form, integrated on (η, ν) with ν̇ from the formula above.
        let mut ground =
            VehicleState { eta: eta0, nu: ground_velocity(&nu_r0, &EulerTrig::of(&eta0), &v_c) };
        let rhs = |s: &VehicleState| -> VehicleState {
            let t = EulerTrig::of(&s.eta);
            let c_b = t.rotation().transpose() * v_c;
            let mut rel = *s;
            rel.nu[0] -= c_b[0];
            rel.nu[1] -= c_b[1];
            rel.nu[2] -= c_b[2];
            let d_rel = plant.state_dot(&rel, &act);
            let omega = Vector3::new(s.nu[3], s.nu[4], s.nu[5]);
            let spin = omega.cross(&c_b);
            let mut nu_dot = d_rel.nu;
            nu_dot[0] -= spin[0];
            nu_dot[1] -= spin[1];
            nu_dot[2] -= spin[2];
            let eta_dot = crate::sim::model::eta_dot(&s.eta, &s.nu);
            VehicleState { eta: eta_dot, nu: nu_dot }
        };
        for _ in 0..2000 {
            let (next, t) = step_in_current(&plant, &eta, &nu_r, &trig, &act, dt, &v_c);
            (eta, nu_r, trig) = (next.eta, next.nu, t);
            ground = crate::sim::model::rk4_step_with(&ground, dt, rhs);
        }
        let nu = ground_velocity(&nu_r, &EulerTrig::of(&eta), &v_c);
        let d_eta = (ground.eta - eta).amax();
        let d_nu = (ground.nu - nu).amax();
        assert!(d_eta < 1e-8 && d_nu < 1e-9, "forms differ: η by {d_eta:e}, ν by {d_nu:e}");
        // And the run did turn, so the −ω × v_c^b term mattered.
        assert!(eta[5].abs() > 1.0, "ψ = {}", eta[5]);
    }

    #[test]
    fn a_constant_current_is_constant_and_displaces_the_water() {
        let spec = CurrentSpec { velocity_mps: [0.5, -0.2, 0.0], ..CurrentSpec::default() };
        let mut c = Current::new(&spec, 0.01, 3);
        for _ in 0..1000 {
            c.advance(0.01);
        }
        assert_eq!(c.velocity_mps(), Vector3::new(0.5, -0.2, 0.0));
        assert!((c.displacement_m() - Vector3::new(5.0, -2.0, 0.0)).amax() < 1e-12);
    }

    #[test]
    fn the_random_part_is_seeded() {
        let spec = CurrentSpec {
            velocity_mps: [0.0; 3],
            random: Some(RandomCurrentSpec { std_mps: [0.1, 0.1, 0.0], time_constant_s: 5.0 }),
            ..CurrentSpec::default()
        };
        let run = |seed| {
            let mut c = Current::new(&spec, 0.1, seed);
            (0..100)
                .map(|_| {
                    c.advance(0.1);
                    c.velocity_mps()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
        assert!(run(1).iter().all(|v| v.z == 0.0), "σ = 0 on an axis keeps it still");
    }

    #[test]
    fn speed_and_direction_add_a_horizontal_current() {
        let spec = CurrentSpec {
            velocity_mps: [0.0, 0.0, 0.1],
            speed_mps: Some(0.3),
            direction_deg: Some(90.0),
            ..CurrentSpec::default()
        };
        let v = spec.mean_mps();
        assert!(v[0].abs() < 1e-15 && (v[1] - 0.3).abs() < 1e-15 && v[2] == 0.1, "{v:?}");
        let spec = CurrentSpec { speed_mps: Some(0.2), direction_deg: Some(225.0), ..spec };
        let v = spec.mean_mps();
        let h = 0.2 / 2f64.sqrt();
        assert!((v[0] + h).abs() < 1e-15 && (v[1] + h).abs() < 1e-15, "{v:?}");
    }
}
