//! Step responses of the autopilot on the 6-DOF REMUS 100 (dt = 0.01 s, the commands through
//! `VehicleModel::saturate` as the world applies them). Figures: `docs/autopilot.md`.

use nalgebra::Vector6;
use shoal::sim::control::autopilot::*;
use shoal::sim::model::{Actuators, Plant, PlantKind, VehicleModel, VehicleParams, VehicleState};

const DT: f64 = 0.01;

fn plant() -> Plant {
    Plant::new(VehicleModel::new(VehicleParams::remus100()).unwrap(), PlantKind::SixDof)
}

/// One recorded step: time from the start of the recording, state after the step, command.
#[derive(Debug, Clone, Copy)]
struct Row {
    t: f64,
    s: VehicleState,
    cmd: Actuators,
}

/// Flies `sp(t)` from `state` for `t_end` s; returns the autopilot, the last state and the rows.
fn fly(
    p: &Plant,
    ap: &mut Autopilot,
    mut state: VehicleState,
    t_end: f64,
    sp: impl Fn(f64) -> Setpoint,
) -> (VehicleState, Vec<Row>) {
    let n = (t_end / DT).round() as usize;
    let mut rows = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * DT;
        let cmd = ap.command(p, &state, &sp(t));
        let (applied, _) = p.model.saturate(cmd);
        state = p.step(&state, &applied, DT);
        rows.push(Row { t: t + DT, s: state, cmd });
    }
    (state, rows)
}

fn straight(u: f64, z: f64) -> VehicleState {
    VehicleState {
        eta: Vector6::new(0.0, 0.0, z, 0.0, 0.0, 0.0),
        nu: Vector6::new(u, 0.0, 0.0, 0.0, 0.0, 0.0),
    }
}

fn sp(u: f64, z: f64, psi_deg: f64) -> Setpoint {
    Setpoint {
        speed_mps: u,
        vertical: Vertical::DepthM(z),
        lateral: Lateral::HeadingRad(psi_deg.to_radians()),
    }
}

/// Steady straight flight at `u`, depth `z`, heading 0: 60 s under the autopilot from rest
/// in attitude, so the roll due to the propeller torque and the integrators have settled.
fn trimmed(p: &Plant, u: f64, z: f64, psi_deg: f64) -> (Autopilot, VehicleState) {
    let mut ap = Autopilot::new(&AutopilotGains::default(), DT);
    let mut s0 = straight(u, z);
    s0.eta[5] = psi_deg.to_radians();
    let (s, _) = fly(p, &mut ap, s0, 60.0, |_| sp(u, z, psi_deg));
    (ap, s)
}

/// Figures of a step response of `y` towards `target` from `y0`.
#[derive(Debug)]
struct Step {
    overshoot: f64,
    /// First time after which |y − target| ≤ band for good.
    settled_s: f64,
}

fn step_figures(rows: &[Row], y: impl Fn(&Row) -> f64, y0: f64, target: f64, band: f64) -> Step {
    let dir = (target - y0).signum();
    let overshoot = rows.iter().map(|r| dir * (y(r) - target)).fold(0.0, f64::max);
    let last_out = rows.iter().rposition(|r| (y(r) - target).abs() > band);
    let settled_s = last_out.map_or(0.0, |i| rows[i].t);
    Step { overshoot, settled_s }
}

/// Sign changes per second of the increments of `x`, over rows; increments below 1e-12 rad
/// (rounding once the command has converged) are skipped.
fn sign_changes_per_s(rows: &[Row], x: impl Fn(&Row) -> f64) -> f64 {
    let mut last = 0.0f64;
    let mut changes = 0usize;
    for w in rows.windows(2) {
        let d = x(&w[1]) - x(&w[0]);
        if d.abs() < 1e-12 {
            continue;
        }
        if last != 0.0 && d.signum() != last {
            changes += 1;
        }
        last = d.signum();
    }
    changes as f64 / (rows.last().unwrap().t - rows[0].t)
}

fn heading_step(u: f64) -> (Step, Vec<Row>) {
    let p = plant();
    let (mut ap, s0) = trimmed(&p, u, 10.0, 0.0);
    let psi0 = s0.eta[5];
    let (_, rows) = fly(&p, &mut ap, s0, 60.0, |_| sp(u, 10.0, 45.0));
    let f = step_figures(&rows, |r| r.s.eta[5].to_degrees(), psi0.to_degrees(), 45.0, 2.0);
    (f, rows)
}

fn max_abs(rows: &[Row], x: impl Fn(&Row) -> f64) -> f64 {
    rows.iter().map(|r| x(r).abs()).fold(0.0, f64::max)
}

fn depth_step(u: f64) -> (Step, Vec<Row>, f64) {
    let p = plant();
    let (mut ap, s0) = trimmed(&p, u, 10.0, 0.0);
    let (_, rows) = fly(&p, &mut ap, s0, 120.0, |_| sp(u, 20.0, 0.0));
    let f = step_figures(&rows, |r| r.s.eta[2], s0.eta[2], 20.0, 0.5);
    (f, rows, s0.eta[2])
}

fn print_heading(u: f64, f: &Step, rows: &[Row]) {
    println!(
        "heading 0 -> 45 deg at {u} m/s: overshoot {:.3} deg, within 2 deg from {:.2} s, \
         |rudder| <= {:.2} deg, |roll| <= {:.2} deg",
        f.overshoot,
        f.settled_s,
        max_abs(rows, |r| r.cmd.rudder_rad).to_degrees(),
        max_abs(rows, |r| r.s.eta[3]).to_degrees()
    );
}

#[test]
fn heading_step_of_45_degrees_at_1_5_mps() {
    let (f, rows) = heading_step(1.5);
    print_heading(1.5, &f, &rows);
    assert!(f.overshoot < 4.5, "{f:?}");
    assert!(f.settled_s <= 20.0, "{f:?}");
}

#[test]
fn heading_step_of_45_degrees_at_1_and_3_mps() {
    for u in [1.0, 3.0] {
        let (f, rows) = heading_step(u);
        print_heading(u, &f, &rows);
        assert!(f.overshoot < 4.5, "{u} m/s: {f:?}");
        assert!(f.settled_s <= 20.0, "{u} m/s: {f:?}");
    }
}

#[test]
fn depth_step_of_10_m_at_1_5_mps() {
    let (f, rows, z0) = depth_step(1.5);
    let max_pitch = max_abs(&rows, |r| r.s.eta[4]).to_degrees();
    println!(
        "depth {z0:.3} -> 20 m at 1.5 m/s: overshoot {:.3} m, within 0.5 m from {:.2} s, \
         |pitch| <= {max_pitch:.2} deg, |stern| <= {:.2} deg",
        f.overshoot,
        f.settled_s,
        max_abs(&rows, |r| r.cmd.stern_rad).to_degrees()
    );
    assert!((z0 - 10.0).abs() < 0.05, "trimmed at {z0} m");
    assert!(f.overshoot < 1.0, "{f:?}");
    assert!(f.settled_s <= 60.0, "{f:?}");
    assert!(max_pitch <= 30.0, "{max_pitch}");
}

#[test]
fn depth_step_of_10_m_at_1_and_3_mps() {
    for u in [1.0, 3.0] {
        let (f, rows, z0) = depth_step(u);
        let max_pitch = max_abs(&rows, |r| r.s.eta[4]).to_degrees();
        println!(
            "depth {z0:.3} -> 20 m at {u} m/s: overshoot {:.3} m, within 0.5 m from {:.2} s, \
             |pitch| <= {max_pitch:.2} deg, |stern| <= {:.2} deg",
            f.overshoot,
            f.settled_s,
            max_abs(&rows, |r| r.cmd.stern_rad).to_degrees()
        );
        assert!(f.overshoot < 1.0, "{u} m/s: {f:?}");
        assert!(f.settled_s <= 60.0, "{u} m/s: {f:?}");
        assert!(max_pitch <= 30.0, "{u} m/s: {max_pitch}");
    }
}

#[test]
fn speed_step_from_1_to_1_5_mps() {
    let p = plant();
    let (mut ap, s0) = trimmed(&p, 1.0, 10.0, 0.0);
    let (_, rows) = fly(&p, &mut ap, s0, 60.0, |_| sp(1.5, 10.0, 0.0));
    let f = step_figures(&rows, |r| r.s.nu[0], s0.nu[0], 1.5, 0.05);
    println!(
        "speed {:.4} -> 1.5 m/s: overshoot {:.4} m/s, within 0.05 m/s from {:.2} s, \
         thrust in [{:.2}, {:.2}] N",
        s0.nu[0],
        f.overshoot,
        f.settled_s,
        rows.iter().map(|r| r.cmd.thrust_n).fold(f64::INFINITY, f64::min),
        rows.iter().map(|r| r.cmd.thrust_n).fold(0.0, f64::max)
    );
    assert!((s0.nu[0] - 1.0).abs() < 0.01, "trimmed at {} m/s", s0.nu[0]);
    assert!(f.settled_s <= 15.0, "{f:?}");
}

/// Speed `u`, depth 10 → 15 m, heading 45 → 180° for 120 s from trim; the figures of the last
/// 30 s.
fn combined(u: f64) {
    let p = plant();
    let (mut ap, s0) = trimmed(&p, u, 10.0, 45.0);
    let (_, rows) = fly(&p, &mut ap, s0, 120.0, |_| sp(u, 15.0, 180.0));
    let fin_max = AutopilotGains::default().max_fin_deg;
    let stern_max = max_abs(&rows, |r| r.cmd.stern_rad).to_degrees();
    let rudder_max = max_abs(&rows, |r| r.cmd.rudder_rad).to_degrees();
    let tail = &rows[rows.len() - 3000..];
    let stern_changes = sign_changes_per_s(tail, |r| r.cmd.stern_rad);
    let rudder_changes = sign_changes_per_s(tail, |r| r.cmd.rudder_rad);
    let z_err = max_abs(tail, |r| r.s.eta[2] - 15.0);
    let psi_err = max_abs(tail, |r| r.s.eta[5] - std::f64::consts::PI).to_degrees();
    println!(
        "combined at {u} m/s: |stern| <= {stern_max:.2} deg, |rudder| <= {rudder_max:.2} deg; \
         last 30 s: {stern_changes:.3} (stern) and {rudder_changes:.3} (rudder) sign changes of \
         the increments per s, |z - 15| <= {z_err:.4} m, |psi - 180| <= {psi_err:.4} deg"
    );
    assert!(stern_max <= fin_max && rudder_max <= fin_max, "{u} m/s");
    assert!(stern_changes <= 0.5 && rudder_changes <= 0.5, "{u} m/s");
    assert!(z_err < 0.5 && psi_err < 2.0, "{u} m/s: not settled: {z_err} m, {psi_err} deg");
}

#[test]
fn combined_schedule_has_no_fin_chatter() {
    combined(1.5);
}

#[test]
fn combined_schedule_has_no_fin_chatter_at_1_and_3_mps() {
    combined(1.0);
    combined(3.0);
}

#[test]
fn two_runs_give_identical_bits() {
    let run = || {
        let p = plant();
        let (mut ap, s0) = trimmed(&p, 1.5, 10.0, 45.0);
        fly(&p, &mut ap, s0, 30.0, |t| sp(1.5 + t / 60.0, 15.0, 180.0)).1
    };
    let (a, b) = (run(), run());
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        let bits = |r: &Row| {
            let mut v: Vec<u64> =
                r.s.eta.iter().chain(r.s.nu.iter()).map(|x| x.to_bits()).collect();
            v.extend([r.cmd.thrust_n, r.cmd.stern_rad, r.cmd.rudder_rad].map(f64::to_bits));
            v
        };
        assert_eq!(bits(x), bits(y));
    }
}

#[test]
fn pitch_and_yaw_rate_set_points_are_flown() {
    let p = plant();
    let (mut ap, s0) = trimmed(&p, 1.5, 30.0, 0.0);
    let set = Setpoint {
        speed_mps: 1.5,
        vertical: Vertical::PitchRad(10f64.to_radians()),
        lateral: Lateral::YawRateRadps(5f64.to_radians()),
    };
    let (_, rows) = fly(&p, &mut ap, s0, 40.0, |_| set);
    let tail = &rows[rows.len() - 1000..];
    let pitch_err = max_abs(tail, |r| r.s.eta[4] - 10f64.to_radians()).to_degrees();
    let rate = |r: &Row| {
        let (sp, cp) = r.s.eta[3].sin_cos();
        (r.s.nu[4] * sp + r.s.nu[5] * cp) / r.s.eta[4].cos()
    };
    let rate_err = max_abs(tail, |r| rate(r) - 5f64.to_radians()).to_degrees();
    println!(
        "pitch 10 deg, yaw rate 5 deg/s: last 10 s within {pitch_err:.4} deg, {rate_err:.4} deg/s"
    );
    assert!(pitch_err < 0.5 && rate_err < 0.2);
}

#[test]
fn check_setpoint_refuses_non_finite_and_out_of_range_values() {
    let ok = sp(1.5, 10.0, 0.0);
    assert_eq!(check_setpoint(&ok), Ok(()));
    for z in [0.0, 100.0] {
        assert_eq!(check_setpoint(&Setpoint { vertical: Vertical::DepthM(z), ..ok }), Ok(()));
    }
    for z in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1.0, 101.0] {
        let e = check_setpoint(&Setpoint { vertical: Vertical::DepthM(z), ..ok }).unwrap_err();
        assert_eq!(e.0, "depth_m", "{z}: {e:?}");
    }
    for u in [f64::NAN, f64::INFINITY, -0.1, 3.01] {
        assert_eq!(check_setpoint(&Setpoint { speed_mps: u, ..ok }).unwrap_err().0, "speed_mps");
    }
    for t in [f64::NAN, 0.53, -0.53] {
        let s = Setpoint { vertical: Vertical::PitchRad(t), ..ok };
        assert_eq!(check_setpoint(&s).unwrap_err().0, "pitch_rad");
    }
    for h in [f64::NAN, f64::INFINITY] {
        let s = Setpoint { lateral: Lateral::HeadingRad(h), ..ok };
        assert_eq!(check_setpoint(&s).unwrap_err().0, "heading_rad");
    }
    let s = Setpoint { lateral: Lateral::HeadingRad(-7.0), ..ok };
    assert_eq!(check_setpoint(&s), Ok(()));
    for r in [f64::NAN, 0.35, -0.35] {
        let s = Setpoint { lateral: Lateral::YawRateRadps(r), ..ok };
        assert_eq!(check_setpoint(&s).unwrap_err().0, "yaw_rate_radps");
    }
}

#[test]
fn gains_default_from_an_empty_object_and_refuse_unknown_fields() {
    let g: AutopilotGains = serde_json::from_str("{}").unwrap();
    assert_eq!(g, AutopilotGains::default());
    assert!(g.problems().is_empty(), "{:?}", g.problems());
    let back: AutopilotGains = serde_json::from_value(serde_json::to_value(&g).unwrap()).unwrap();
    assert_eq!(back, g);
    assert!(serde_json::from_str::<AutopilotGains>(r#"{"max_fin": 10}"#).is_err());
    let bad = AutopilotGains {
        max_fin_deg: 0.0,
        max_pitch_deg: 45.0,
        pitch_damping: f64::NAN,
        thrust_min_n: 1.0,
        ..AutopilotGains::default()
    };
    let names: Vec<String> = bad.problems().into_iter().map(|(n, _)| n).collect();
    for n in ["max_fin_deg", "max_pitch_deg", "pitch_damping", "thrust_min_n"] {
        assert!(names.iter().any(|x| x == n), "{n} missing from {names:?}");
    }
}
