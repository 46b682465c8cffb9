//! The formation controller against what cannot be fudged: Theorem 1's exponential decay on
//! the paper's own design model, and the paper's scenario (Figs. 1–4) on the 6-DOF REMUS with
//! the acceptance windows of `docs/controller.md` ("What Shoal measures on REMUS").

use shoal::run::run_scenario;
use shoal::sim::scenario::{Limits, Scenario, parse_scenario, preset};
use shoal::sim::world::{EventKind, FormationFrame, Frame, Summary, World};
use std::f64::consts::PI;

const DEG: f64 = PI / 180.0;

/// Runs `s` to the end, returning every frame (every step) and the summary.
fn run_all(s: &Scenario) -> (Vec<Frame>, Summary, Vec<EventKind>) {
    let mut w = World::new(s, &Limits::default()).expect("valid scenario");
    let mut frames = vec![w.frame().clone()];
    let mut events: Vec<EventKind> = w.events().iter().map(|e| e.kind.clone()).collect();
    while !w.is_done() {
        w.step().expect("the run does not diverge");
        frames.push(w.frame().clone());
        events.extend(w.events().iter().map(|e| e.kind.clone()));
    }
    (frames, w.summary(), events)
}

fn formation(f: &Frame, i: usize) -> FormationFrame {
    f.vehicles[i].formation.expect("formation frame")
}

fn total_v2(f: &Frame) -> f64 {
    (0..f.vehicles.len()).map(|i| formation(f, i).v2).sum()
}

/// The theorem's setting: the 5-DOF design model as the plant, exact f's, no saturation, no
/// obstacles, no u^D clamp, and initial states that keep Assumption 1: each vehicle 8–12 m
/// behind its leader, pointed at it, at 3 m/s. The leaders fly the paper's descending helix
/// from t = 0, so the leader acceleration enters u̇^D throughout.
fn theorem_scenario(derivatives: &str) -> Scenario {
    theorem_scenario_at(derivatives, -30.0, 0.0)
}

/// The theorem scenario with the leaders' helix at `pitch_deg`.
fn theorem_scenario_at(derivatives: &str, pitch_deg: f64, yaw_error_deg: f64) -> Scenario {
    let leaders = [[50.0, 30.0, 18.0], [50.0, 0.0, 1.0], [65.0, 0.0, 27.0], [35.0, 0.0, 27.0]];
    let offsets: [[f64; 3]; 4] =
        [[-10.0, 2.0, 1.0], [-8.0, -3.0, -2.0], [-12.0, 1.0, 2.0], [-9.0, -2.0, 0.0]];
    let vehicles: Vec<String> = leaders
        .iter()
        .zip(offsets)
        .map(|(l, o)| {
            let p = [l[0] + o[0], l[1] + o[1], l[2] + o[2]];
            let e = [-o[0], -o[1], -o[2]];
            let psi = e[1].atan2(e[0]) / DEG + yaw_error_deg;
            let theta = (-e[2]).atan2(e[0].hypot(e[1])) / DEG;
            format!(
                r#"{{"initial": {{"position_m": [{}, {}, {}], "attitude_deg": [0, {theta}, {psi}], "velocity_mps": [3, 0.3, 0.6]}}}}"#,
                p[0], p[1], p[2]
            )
        })
        .collect();
    let text = format!(
        r#"{{"name": "theorem-1", "duration_s": 20, "dt_s": 0.01, "record_every_s": 0.01,
            "plant": "design_model", "vehicles": [{}],
            "control": {{"kind": "formation", "u_min_mps": null, "derivatives": "{derivatives}"}},
            "structure": {{"leaders_m": {leaders:?},
                           "motion": [{{"from_s": 0, "speed_mps": 3, "pitch_deg": {pitch_deg}, "yaw_deg": 0, "yaw_rate_dps": -3.43775}}]}}}}"#,
        vehicles.join(", ")
    );
    parse_scenario(&text).expect("the theorem scenario parses")
}

/// Theorem 1: V₂(t) ≤ V₂(0) e^{−λt}, λ = 1.7 s⁻¹, and every error → 0. With the command
/// filter the bound holds up to the filter's error; a faithful implementation fits ≈ 1.96 s⁻¹.
#[test]
fn theorem_1_exponential_decay_on_the_design_model() {
    let (frames, summary, _) = run_all(&theorem_scenario("command_filter"));
    let lambda = summary.lambda_per_s.unwrap();
    assert!((lambda - 1.7).abs() < 1e-12);
    let v0 = total_v2(&frames[0]);
    let mut worst = 0.0f64;
    for f in &frames {
        let v = total_v2(f);
        if v < 1e-12 * v0 {
            break; // rounding floor
        }
        worst = worst.max(v / (v0 * (-lambda * f.t_s).exp()));
    }
    assert!(worst <= 1.0 + 1e-3, "V₂ exceeds V₂(0)e^(−λt) by a factor {worst}");
    let fit = summary.v2_rate.expect("a rate fit");
    assert!((1.8..2.2).contains(&fit.rate_per_s), "fitted rate {fit:?}");
    let end = frames.last().unwrap();
    for i in 0..4 {
        let f = formation(end, i);
        for (name, x, tol) in [
            ("r_e − c", f.range_error_m, 1e-5),
            ("u_le", f.u_le_mps, 1e-5),
            ("θ_le", f.theta_le_rad, 1e-8),
            ("ψ_le", f.psi_le_rad, 1e-8),
            ("e_q", f.e_q_radps, 1e-8),
            ("e_r", f.e_r_radps, 1e-8),
        ] {
            assert!(x.abs() < tol, "vehicle {i}: {name} = {x:e} at the end");
        }
    }
}

/// With α̇ differentiated instead of filtered, the proof's inequality (30) holds step by step:
/// V₂(t + dt) ≤ V₂(t) e^{−λ dt} (up to the integrator's and the differentiation's error,
/// a relative 1e-4 per step), until V₂ reaches the rounding floor.
#[test]
fn theorem_1_decay_holds_at_every_step_with_exact_derivatives() {
    let (frames, summary, _) = run_all(&theorem_scenario("differentiated"));
    let lambda = summary.lambda_per_s.unwrap();
    let v0 = total_v2(&frames[0]);
    let mut checked = 0;
    for pair in frames.windows(2) {
        let (a, b) = (total_v2(&pair[0]), total_v2(&pair[1]));
        if a < 1e-9 * v0 {
            break;
        }
        let dt = pair[1].t_s - pair[0].t_s;
        let bound = a * (-lambda * dt).exp();
        assert!(
            b <= bound * (1.0 + 1e-4),
            "t = {}: V₂ went {a:e} → {b:e}, bound {bound:e}",
            pair[0].t_s
        );
        checked += 1;
    }
    assert!(checked > 500, "only {checked} steps checked");
}

/// Eq. (29) as an identity: on the design model with exact derivatives, the rate of V₂ is
/// −Σ [γ_R k_R (r_e − c)² + k_u u_le² + k_θ θ_le² + k_ψ ψ_le² + k_q e_q² + k_r e_r²].
/// (The paper prints k_R (r_e − c)² in (18), (22), (29): substituting (9) into
/// γ_R (r_e − c) ṙ_e gives γ_R k_R (r_e − c)², which is also what λ's 2k_R term assumes.)
/// Checked over each step with the trapezoid rule (error O(dt²)).
#[test]
fn lyapunov_rate_equals_the_dissipation_of_eq_29() {
    // A steep helix (−60°, sec θ = 2) and headings 25° off, so that misprint 2's sec θ matters.
    let (frames, _, _) = run_all(&theorem_scenario_at("differentiated", -60.0, 25.0));
    let g = shoal::sim::control::Gains::default();
    let dissipation = |f: &Frame| -> f64 {
        (0..f.vehicles.len())
            .map(|i| {
                let e = formation(f, i);
                g.gamma_range * g.k_range * e.range_error_m.powi(2)
                    + g.k_u * e.u_le_mps.powi(2)
                    + g.k_theta * e.theta_le_rad.powi(2)
                    + g.k_psi * e.psi_le_rad.powi(2)
                    + g.k_q * e.e_q_radps.powi(2)
                    + g.k_r * e.e_r_radps.powi(2)
            })
            .sum()
    };
    let v0 = total_v2(&frames[0]);
    let mut worst = 0.0f64;
    for pair in frames.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        if total_v2(a) < 1e-6 * v0 {
            break;
        }
        let dt = b.t_s - a.t_s;
        let rate = (total_v2(b) - total_v2(a)) / dt;
        let predicted = -0.5 * (dissipation(a) + dissipation(b));
        worst = worst.max((rate - predicted).abs() / predicted.abs());
    }
    // Measured: 1.4 % at worst. Eq. (4) (θ_l = θ + θ_a, ψ_l = ψ + ψ_a as the direction of
    // flight) is exact only when θ_a or ψ_a is zero, so (11) and hence (29) hold only to that
    // order here. Undoing misprint fix 2's r_ref = α_r cos θ gives 35 %, fix 4 gives 6.7 %.
    assert!(worst < 2e-2, "V̇₂ departs from −dissipation by {worst:e} (relative)");
}

/// Acceptance windows of the paper's scenario on REMUS (straight: 100–120 s, helix: 250–300 s).
struct Window {
    range_error_m: f64,
    theta_le_deg: f64,
    psi_le_deg: f64,
    speed_error_mps: f64,
    helix_pitch_deg: f64,
    helix_lag_deg: f64,
    fin_saturated_steps: usize,
}

fn window(frames: &[Frame], from_s: f64, to_s: f64, helix: bool) -> Window {
    let mut w = Window {
        range_error_m: 0.0,
        theta_le_deg: 0.0,
        psi_le_deg: 0.0,
        speed_error_mps: 0.0,
        helix_pitch_deg: 0.0,
        helix_lag_deg: 0.0,
        fin_saturated_steps: 0,
    };
    // The reference steps at 120 s: the straight window ends just before it.
    for f in frames.iter().filter(|f| f.t_s >= from_s && (f.t_s < to_s || (helix && f.t_s <= to_s)))
    {
        for (i, v) in f.vehicles.iter().enumerate() {
            let fm = formation(f, i);
            w.range_error_m = w.range_error_m.max(fm.range_error_m.abs());
            w.theta_le_deg = w.theta_le_deg.max(fm.theta_le_rad.abs() / DEG);
            w.psi_le_deg = w.psi_le_deg.max(fm.psi_le_rad.abs() / DEG);
            // u_ld A = Ṗ_d · ê.
            let e: Vec<f64> = (0..3).map(|k| fm.leader_m[k] - v.state.eta[k]).collect();
            let r_e = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
            let (ct, st) = (fm.leader_theta_rad.cos(), fm.leader_theta_rad.sin());
            let vd = [
                fm.leader_u_mps * ct * fm.leader_psi_rad.cos(),
                fm.leader_u_mps * ct * fm.leader_psi_rad.sin(),
                -fm.leader_u_mps * st,
            ];
            let u_ld_a = (vd[0] * e[0] + vd[1] * e[1] + vd[2] * e[2]) / r_e;
            w.speed_error_mps = w.speed_error_mps.max((fm.u_l_mps - u_ld_a).abs());
            if helix {
                w.helix_pitch_deg = w.helix_pitch_deg.max((fm.theta_l_rad / DEG + 15.0).abs());
                let lag = shoal::sim::control::wrap_angle(fm.psi_l_rad - fm.leader_psi_rad) / DEG;
                w.helix_lag_deg = w.helix_lag_deg.max((lag - 3.44).abs());
            }
            w.fin_saturated_steps += usize::from(v.saturated[1] || v.saturated[2]);
        }
    }
    w
}

fn assert_paper_windows(
    name: &str,
    check_speed_and_helix: bool,
) -> (Vec<Frame>, Summary, Vec<EventKind>) {
    let (frames, summary, events) = run_all(&preset(name).unwrap());
    for (label, from, to, helix) in
        [("straight", 100.0, 120.0, false), ("helix", 250.0, 300.0, true)]
    {
        let w = window(&frames, from, to, helix);
        assert!(w.range_error_m < 0.05, "{name} {label}: |r_e − c| up to {} m", w.range_error_m);
        assert!(w.theta_le_deg < 0.5, "{name} {label}: |θ_le| up to {}°", w.theta_le_deg);
        assert!(w.psi_le_deg < 0.5, "{name} {label}: |ψ_le| up to {}°", w.psi_le_deg);
        if check_speed_and_helix {
            assert!(
                w.speed_error_mps < 0.02,
                "{name} {label}: |u_l − u_ld A| up to {}",
                w.speed_error_mps
            );
            if helix {
                assert!(
                    w.helix_pitch_deg < 0.3,
                    "{name}: |θ_l + 15°| up to {}°",
                    w.helix_pitch_deg
                );
                assert!(
                    w.helix_lag_deg < 0.3,
                    "{name}: ψ_l − ψ_ld off the 3.44° lag by {}°",
                    w.helix_lag_deg
                );
            }
        } else {
            assert_eq!(w.fin_saturated_steps, 0, "{name} {label}: fins saturated");
        }
    }
    (frames, summary, events)
}

#[test]
fn paper_scenario_without_obstacles_converges_on_remus() {
    let (_, summary, _) = assert_paper_windows("paper-no-obstacles", true);
    for v in &summary.vehicles {
        let f = v.formation.as_ref().unwrap();
        let t = f.converged_s.expect("converged on the straight leg");
        assert!((5.0..40.0).contains(&t), "vehicle {}: converged after {t} s", v.vehicle);
        assert!(f.reconverged_s[0].is_some(), "vehicle {} re-converges on the helix", v.vehicle);
    }
}

#[test]
fn paper_scenario_with_avoidance_converges_and_keeps_clear() {
    let (frames, summary, events) = assert_paper_windows("paper-fig1-avoid", true);
    let min_clearance = frames
        .iter()
        .flat_map(|f| (0..4).map(move |i| formation(f, i).clearance_m))
        .fold(f64::INFINITY, f64::min);
    assert!(min_clearance >= 0.5, "closest approach {min_clearance} m");
    for v in &summary.vehicles {
        assert!(!v.formation.as_ref().unwrap().collided);
    }
    // Each vehicle's sonar found the obstacle on its track.
    let detected =
        events.iter().filter(|e| matches!(e, EventKind::ObstacleDetected { .. })).count();
    assert!(detected >= 4, "{detected} detections");
}

#[test]
fn paper_gamma_gamma_is_too_weak_to_avoid_and_says_so() {
    let (_, summary, events) = run_all(&preset("paper-fig1").unwrap());
    // Vehicle 1 meets obstacle 0, vehicles 2-3 obstacle 1, vehicle 0 obstacle 2.
    for (vehicle, obstacle) in [(0, 2), (1, 0), (2, 1), (3, 1)] {
        let f = summary.vehicles[vehicle].formation.as_ref().unwrap();
        assert!(f.min_clearance_m[obstacle] < 0.0, "vehicle {vehicle} clears obstacle {obstacle}");
        assert!(f.collided);
    }
    assert!(events.iter().any(|e| matches!(e, EventKind::CollisionStart)));
}

#[test]
fn realistic_speed_with_scheduled_gains_converges_without_fin_saturation() {
    let (_, summary, _) = assert_paper_windows("remus-realistic", false);
    assert!((summary.lambda_per_s.unwrap() - 0.85).abs() < 1e-12, "λ scales with s = 0.5");
}

/// As printed (propeller torque ∝ thrust, no thrust or speed limit) the scenario diverges: the
/// run must end as a clean failure naming the vehicle, the time and the quantity — no panic,
/// no NaN in the recorded output.
#[test]
fn paper_as_printed_fails_cleanly() {
    let outcome =
        run_scenario(&preset("paper-as-printed").unwrap(), &Limits::default(), 0, |_, _| {})
            .unwrap();
    let failure = outcome.failure.expect("the printed scenario diverges");
    let reason = failure.to_string();
    assert!(reason.starts_with("vehicle "), "{reason}");
    assert!(
        reason.contains("at t=")
            && (reason.contains("speed")
                || reason.contains("pitch")
                || reason.contains("rate")
                || reason.contains("not finite")),
        "{reason}"
    );
    let t = match failure {
        shoal::sim::world::SimError::Diverged { t_s, .. } => t_s,
        other => panic!("unexpected {other:?}"),
    };
    assert!(t < 2.0, "diverged only at {t} s");
    for k in 0..outcome.trajectory.n_rows() {
        assert!(outcome.trajectory.row(k).iter().all(|x| !x.is_nan()), "NaN in row {k}");
    }
}

/// Path tracking flies the leader's attitude (θ_ld, ψ_ld) and has no lateral feedback; path
/// following points at the leader. From the theorem's start (behind the leaders, with 2–3.6 m
/// of lateral offset d) on the 6-DOF plant and a straight leader path: following closes to
/// r_e = c; tracking matches the leader's attitude but cannot remove d, so it settles at a
/// range r_e ≥ max(c, d), within d of c.
#[test]
fn path_tracking_keeps_lateral_offsets_that_path_following_removes() {
    let mut s = theorem_scenario("command_filter");
    s.plant = shoal::sim::model::PlantKind::SixDof;
    for v in &mut s.vehicles {
        v.params = preset("paper-no-obstacles").unwrap().vehicles[0].params.clone();
    }
    let motion = &mut s.structure.as_mut().unwrap().motion[0];
    motion.pitch_deg = 0.0;
    motion.yaw_rate_dps = None;
    s.duration_s = 60.0;
    let lateral: Vec<f64> = s
        .vehicles
        .iter()
        .zip(&s.structure.as_ref().unwrap().leaders_m)
        .map(|(v, l)| (l[1] - v.initial.position_m[1]).hypot(l[2] - v.initial.position_m[2]))
        .collect();
    for mode in [shoal::sim::control::Mode::PathFollowing, shoal::sim::control::Mode::PathTracking]
    {
        if let shoal::sim::control::Control::Formation(f) = &mut s.control {
            f.mode = mode;
        }
        let (frames, _, _) = run_all(&s);
        let end = frames.last().unwrap();
        for (i, d) in lateral.iter().enumerate() {
            let f = formation(end, i);
            let r_e = f.r_e_m;
            match mode {
                shoal::sim::control::Mode::PathFollowing => {
                    assert!((r_e - 3.0).abs() < 0.05, "following, vehicle {i}: r_e = {r_e}")
                }
                shoal::sim::control::Mode::PathTracking => assert!(
                    r_e >= d.max(3.0) - 0.05 && r_e - 3.0 < *d,
                    "tracking, vehicle {i}: r_e = {r_e} with lateral offset {d}"
                ),
            }
            assert!(
                f.theta_le_rad.abs() < 0.5 * DEG && f.psi_le_rad.abs() < 0.5 * DEG,
                "{mode:?} vehicle {i}"
            );
        }
    }
}

#[test]
fn a_rigid_structure_keeps_its_shape_and_the_formation_follows() {
    // A gentler helix than the paper's (−0.02 rad/s): in a rigid structure the outer leaders fly
    // faster (u_ld (1 + ψ̇ × offset)), and the paper's turn would ask for more than the 4 m/s cap.
    let mut s = preset("paper-no-obstacles").unwrap();
    let st = s.structure.as_mut().unwrap();
    st.rigid = true;
    st.motion[1].yaw_rate_dps = Some(-0.02f64.to_degrees());
    let (frames, _, _) = run_all(&s);
    let w = window(&frames, 250.0, 300.0, false);
    assert!(
        w.range_error_m < 0.05 && w.theta_le_deg < 0.5 && w.psi_le_deg < 0.5,
        "range {} θ {} ψ {}",
        w.range_error_m,
        w.theta_le_deg,
        w.psi_le_deg
    );
}

#[test]
fn formation_runs_are_deterministic_to_the_byte() {
    let s = preset("paper-fig1").unwrap();
    let csv = |s: &Scenario| {
        let out = run_scenario(s, &Limits::default(), 0, |_, _| {}).unwrap();
        let mut bytes = Vec::new();
        out.trajectory.write_csv(&mut bytes).unwrap();
        bytes
    };
    assert_eq!(csv(&s), csv(&s));
}

/// Assumption 3: a vehicle held back by a wall it cannot pass is declared trapped and told to
/// stop (u^D = 0).
#[test]
fn a_vehicle_behind_a_wall_is_declared_trapped() {
    let mut s = preset("paper-no-obstacles").unwrap();
    s.vehicles.truncate(1);
    let st = s.structure.as_mut().unwrap();
    st.leaders_m.truncate(1);
    st.motion.truncate(1);
    s.duration_s = 120.0;
    s.obstacles = vec![shoal::sim::world::Obstacle::Box(shoal::sim::world::Cuboid {
        min_m: [150.0, -60.0, -40.0],
        max_m: [155.0, 120.0, 80.0],
    })];
    if let shoal::sim::control::Control::Formation(f) = &mut s.control {
        // A barrier strong enough to hold the vehicle (f_p is finite: weaker ones are crossed).
        f.gains.gamma_gamma = 1000.0;
        f.trapped = Some(shoal::sim::control::formation::TrappedRule {
            range_m: 30.0,
            duration_s: 20.0,
            ..Default::default()
        });
    }
    let (frames, summary, events) = run_all(&s);
    assert!(events.iter().any(|e| matches!(e, EventKind::Trapped)), "no trapped event");
    let f = summary.vehicles[0].formation.as_ref().unwrap();
    assert!(f.trapped);
    assert_eq!(formation(frames.last().unwrap(), 0).u_d_mps, 0.0);
    assert!(f.min_clearance_m[0] > 0.0, "held in front of the wall: {:?}", f.min_clearance_m);
}
