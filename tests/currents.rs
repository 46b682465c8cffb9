//! Formations in a current (README, "Formations in currents"): `remus-realistic` with a steady
//! 0.3 m/s current across its first (northbound) leg and at 45° to it. With the law's model
//! terms at the velocity through the water (`velocity_source` `water`, the default, or
//! `estimated` from the vehicle's current observer) the formation converges as in still
//! water; at the velocity over ground (`ground`, the paper's still-water assumption) it does
//! not — the failure is asserted too, so that it stays documented.

mod common;

use serde_json::{Value, json};
use shoal::sim::scenario::{Limits, preset, scenario_from_json};
use shoal::sim::world::World;

/// Worst |r_e − c| [m], |θ_le|, |ψ_le| [deg] over 250–300 s, fin-saturated steps over
/// 200–300 s, and the world at the end.
struct Outcome {
    range_error_m: f64,
    theta_le_deg: f64,
    psi_le_deg: f64,
    fin_saturated_steps: usize,
    world: World,
}

fn fly(current: Value, velocity_source: Option<&str>) -> Outcome {
    let mut doc = serde_json::to_value(preset("remus-realistic").unwrap()).unwrap();
    doc["disturbances"] = json!({ "current": current });
    if let Some(source) = velocity_source {
        doc["control"]["velocity_source"] = json!(source);
    }
    let s = scenario_from_json(&doc.to_string(), &Limits::default()).expect("a valid document");
    let mut world = World::new(&s, &Limits::default()).unwrap();
    let mut o = Outcome {
        range_error_m: 0.0,
        theta_le_deg: 0.0,
        psi_le_deg: 0.0,
        fin_saturated_steps: 0,
        world: World::new(&s, &Limits::default()).unwrap(),
    };
    while !world.is_done() {
        world.step().unwrap();
        let t = world.frame().t_s;
        for v in &world.frame().vehicles {
            let f = v.formation.unwrap();
            if t >= 250.0 {
                o.range_error_m = o.range_error_m.max(f.range_error_m.abs());
                o.theta_le_deg = o.theta_le_deg.max(f.theta_le_rad.abs().to_degrees());
                o.psi_le_deg = o.psi_le_deg.max(f.psi_le_rad.abs().to_degrees());
            }
            if t >= 200.0 && (v.saturated[1] || v.saturated[2]) {
                o.fin_saturated_steps += 1;
            }
        }
    }
    o.world = world;
    o
}

fn currents() -> [(&'static str, Value); 2] {
    [
        ("across the first leg", json!({"speed_mps": 0.3, "direction_deg": 90})),
        ("at 45° to it", json!({"speed_mps": 0.3, "direction_deg": 45})),
    ]
}

/// The acceptance bounds: |r_e − c| < 0.1 m, |θ_le|, |ψ_le| < 2° over 250–300 s, no fin
/// saturation over 200–300 s, for the default (`water`) and for `estimated`.
#[test]
fn in_a_steady_current_the_formation_converges_with_the_velocity_through_the_water() {
    for (what, current) in currents() {
        for source in [None, Some("estimated")] {
            let o = fly(current.clone(), source);
            let name = source.unwrap_or("default (water)");
            println!(
                "{what}, {name}: |r_e − c| ≤ {:.4} m, |θ_le| ≤ {:.3}°, |ψ_le| ≤ {:.3}°, {} \
                 fin-saturated steps",
                o.range_error_m, o.theta_le_deg, o.psi_le_deg, o.fin_saturated_steps
            );
            assert!(o.range_error_m < 0.1, "{what}, {name}: |r_e − c| = {}", o.range_error_m);
            assert!(o.theta_le_deg < 2.0, "{what}, {name}: |θ_le| = {}°", o.theta_le_deg);
            assert!(o.psi_le_deg < 2.0, "{what}, {name}: |ψ_le| = {}°", o.psi_le_deg);
            assert_eq!(o.fin_saturated_steps, 0, "{what}, {name}: fins saturated");
        }
    }
}

/// `ground`: the model terms read the steady current as a sway/heave acceleration that is
/// not there; the vehicles end off their bearing with the fins on their stops.
#[test]
fn with_the_velocity_over_ground_the_formation_does_not_converge_in_a_current() {
    for (what, current) in currents() {
        let o = fly(current, Some("ground"));
        println!(
            "{what}, ground: |r_e − c| ≤ {:.3} m, |θ_le| ≤ {:.1}°, |ψ_le| ≤ {:.1}°, {} \
             fin-saturated steps",
            o.range_error_m, o.theta_le_deg, o.psi_le_deg, o.fin_saturated_steps
        );
        assert!(o.psi_le_deg > 10.0, "{what}: |ψ_le| only {}°", o.psi_le_deg);
        assert!(o.fin_saturated_steps > 1000, "{what}: {} steps", o.fin_saturated_steps);
    }
}

/// The observer learns the current: every vehicle's v̂_c is within 1 % of |v_c| of the truth
/// by the end (it started from still water), and the velocity source changes nothing in
/// still water for `water` and `ground` (same bytes).
#[test]
fn the_current_observer_learns_the_current_and_still_water_is_unchanged() {
    let o = fly(json!({"velocity_mps": [0.1, 0.2, 0.0]}), Some("estimated"));
    let truth = o.world.current_mps().unwrap();
    for i in 0..4 {
        let est = o.world.estimated_current_mps(i).unwrap();
        let err = (0..3).map(|k| (est[k] - truth[k]).powi(2)).sum::<f64>().sqrt();
        assert!(err < 0.01 * 0.2236, "vehicle {i}: v̂_c = {est:?}, v_c = {truth:?}");
    }
    let still = |source: Option<&str>| {
        let mut doc = serde_json::to_value(preset("paper-fig1").unwrap()).unwrap();
        doc["duration_s"] = json!(30.0);
        if let Some(source) = source {
            doc["control"]["velocity_source"] = json!(source);
        }
        let s = scenario_from_json(&doc.to_string(), &Limits::default()).unwrap();
        let mut world = World::new(&s, &Limits::default()).unwrap();
        let mut frames = Vec::new();
        while !world.is_done() {
            world.step().unwrap();
            frames.push(format!("{:?}", world.frame()));
        }
        frames
    };
    let reference = still(None);
    assert!(still(Some("water")) == reference, "water changed a still-water run");
    assert!(still(Some("ground")) == reference, "ground changed a still-water run");
}

/// README's sweep, `examples/current-sweep.json` (speed 0–0.5 m/s × 8 directions, default
/// `water`), through the CLI: every variant that completes ends converged (final |r_e − c| <
/// 0.1 m, final |θ_le|, |ψ_le| < 3°), and every one that fails does so in the preset's opening
/// manoeuvre (before t = 20 s), not in the current's steady state.
#[test]
fn the_current_sweep_converges_wherever_the_opening_manoeuvre_survives() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let example = std::fs::read_to_string(root.join("examples/current-sweep.json")).unwrap();
    let doc: Value = serde_json::from_str(&example).unwrap();
    let dir = std::env::temp_dir().join(format!("shoal-current-sweep-{}", std::process::id()));
    let text = common::cli_sweep_csv(&doc, &dir);
    std::fs::remove_dir_all(&dir).ok();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (status, simulated, range, theta, psi) = (
        col("status"),
        col("simulated_s"),
        col("max_abs_final_range_error_m"),
        col("max_abs_final_theta_le_rad"),
        col("max_abs_final_psi_le_rad"),
    );
    let (mut completed, mut failed) = (0, 0);
    for line in lines {
        let row: Vec<&str> = line.split(',').collect();
        let num = |k: usize| row[k].parse::<f64>().unwrap();
        match row[status] {
            "completed" => {
                completed += 1;
                assert!(num(range) < 0.1, "{line}");
                assert!(num(theta).to_degrees() < 3.0 && num(psi).to_degrees() < 3.0, "{line}");
            }
            "failed" => {
                failed += 1;
                assert!(num(simulated) < 20.0, "failed late: {line}");
            }
            other => panic!("status {other}: {line}"),
        }
    }
    assert_eq!(completed + failed, 48);
    assert!(completed >= 40, "only {completed} of 48 completed");
}

/// An external controller in a current sees its velocity through the water beside the one
/// over ground (a DVL's water track and bottom lock): at the start the document's initial
/// velocity exactly, and v_ground − v_water = R_nbᵀ v_c; in still water the field is absent.
#[test]
fn an_external_controller_sees_the_velocity_through_the_water() {
    let mut doc = serde_json::to_value(preset("remus-turn").unwrap()).unwrap();
    doc["duration_s"] = json!(5.0);
    doc["control"] = json!({"kind": "external", "level": "actuators", "period_s": 0.1});
    let still = World::new(
        &scenario_from_json(&doc.to_string(), &Limits::default()).unwrap(),
        &Limits::default(),
    )
    .unwrap();
    assert!(still.observation().vehicles.iter().all(|v| v.velocity_water_mps.is_none()));
    doc["disturbances"] = json!({"seed": 1, "current": {"speed_mps": 0.3, "direction_deg": 70.0}});
    let s = scenario_from_json(&doc.to_string(), &Limits::default()).unwrap();
    let world = World::new(&s, &Limits::default()).unwrap();
    let v_c = nalgebra::Vector3::from(world.current_mps().unwrap());
    for (i, v) in world.observation().vehicles.iter().enumerate() {
        let water = v.velocity_water_mps.expect("in a current");
        assert_eq!(water, s.vehicles[i].initial.velocity_mps);
        let [phi, theta, psi] = v.attitude_rad;
        let r_nb = nalgebra::Rotation3::from_euler_angles(phi, theta, psi);
        let d = nalgebra::Vector3::from(v.velocity_mps) - nalgebra::Vector3::from(water);
        assert!((d - r_nb.transpose() * v_c).norm() < 1e-12, "{d:?}");
    }
}
