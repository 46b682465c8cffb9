//! Remark 4: what the surface vessel does with a trapped vehicle (`control.trapped.policy`).
//! One vehicle of the paper's formation meets a wall it cannot pass (a local minimum of the
//! potential: the wall's closest point is straight ahead, the pull of its leader straight
//! through it), is declared trapped by Assumption 3, and then coasts (`coast`) or is recalled
//! to the surface (`surface`); the other three, clear of the wall, converge either way.

use serde_json::{Value, json};
use shoal::sim::scenario::{Limits, Scenario, preset, scenario_from_json};
use shoal::sim::world::{EventKind, Summary, World};

/// The paper's formation with vehicle 1's node at 10 m and vehicles 2 and 3 at 40 m, and a
/// wall across vehicle 1's track (north 150–155 m, east ±12 m, from above the surface to 20 m):
/// at least 18 m from the others' tracks, beyond the potential's 16 m reach.
fn trapped_scenario(policy: &str) -> Scenario {
    let mut doc = serde_json::to_value(preset("paper-no-obstacles").unwrap()).unwrap();
    doc["structure"]["leaders_m"] =
        json!([[50.0, 30.0, 18.0], [50.0, 0.0, 10.0], [65.0, 0.0, 40.0], [35.0, 0.0, 40.0]]);
    for (i, z) in [(1, 10.0), (2, 40.0), (3, 40.0)] {
        doc["vehicles"][i]["initial"]["position_m"][2] = json!(z);
    }
    doc["obstacles"] = json!([{"box": {"min_m": [150, -12, -40], "max_m": [155, 12, 20]}}]);
    doc["control"]["gains"]["gamma_gamma"] = json!(1000.0);
    doc["control"]["trapped"] = json!({"range_m": 30, "duration_s": 20, "policy": policy});
    scenario_from_json(&doc.to_string(), &Limits::default()).expect("a valid document")
}

struct Run {
    summary: Summary,
    events: Vec<(f64, usize, EventKind)>,
    /// Vehicle 1's (t, depth, |thrust| + |stern| + |rudder|) at every step.
    trace: Vec<(f64, f64, f64)>,
}

fn fly(policy: &str) -> Run {
    fly_for(policy, 300.0)
}

fn fly_for(policy: &str, duration_s: f64) -> Run {
    let mut s = trapped_scenario(policy);
    s.duration_s = duration_s;
    let mut world = World::new(&s, &Limits::default()).unwrap();
    let (mut events, mut trace) = (Vec::new(), Vec::new());
    while !world.is_done() {
        world.step().unwrap();
        let f = world.frame();
        for e in world.events() {
            if e.step == f.step {
                events.push((e.t_s, e.vehicle, e.kind.clone()));
            }
        }
        let v = &f.vehicles[1];
        let c = &v.command;
        trace.push((
            f.t_s,
            v.state.eta[2],
            c.thrust_n.abs() + c.stern_rad.abs() + c.rudder_rad.abs(),
        ));
    }
    Run { summary: world.summary(), events, trace }
}

fn others_converge(run: &Run, policy: &str) {
    for i in [0, 2, 3] {
        let f = run.summary.vehicles[i].formation.as_ref().unwrap();
        assert!(!f.trapped, "{policy}: vehicle {i} trapped too");
        assert!(f.converged_s.is_some(), "{policy}: vehicle {i} never converged");
        assert!(
            f.final_range_error_m.abs() < 0.05,
            "{policy}: vehicle {i}: {}",
            f.final_range_error_m
        );
        assert!(!f.collided, "{policy}: vehicle {i} hit the wall");
    }
}

#[test]
fn a_trapped_vehicle_coasts_under_coast() {
    let run = fly("coast");
    let f = run.summary.vehicles[1].formation.as_ref().unwrap();
    assert!(f.trapped && !f.collided, "{f:?}");
    let t_trap = f.trapped_s.expect("trapped_s");
    assert!(f.surfaced_s.is_none());
    assert!(run.events.iter().any(|(t, v, k)| *v == 1 && *k == EventKind::Trapped && *t == t_trap));
    // From the step after the trap, no command at all.
    let after: Vec<_> = run.trace.iter().filter(|(t, _, _)| *t > t_trap + 0.011).collect();
    assert!(
        !after.is_empty() && after.iter().all(|(_, _, c)| *c == 0.0),
        "commands after the trap"
    );
    others_converge(&run, "coast");
}

#[test]
fn a_trapped_vehicle_is_recalled_to_the_surface_under_surface() {
    let run = fly("surface");
    let f = run.summary.vehicles[1].formation.as_ref().unwrap();
    assert!(f.trapped && !f.collided, "{f:?}");
    let (t_trap, t_up) = (f.trapped_s.unwrap(), f.surfaced_s.expect("surfaced_s"));
    println!("trapped at {t_trap:.2} s, surfaced at {t_up:.2} s");
    assert!(t_up > t_trap && t_up - t_trap < 120.0, "{t_trap} → {t_up}");
    assert!(run.events.iter().any(|(t, v, k)| *v == 1 && *k == EventKind::Surfaced && *t == t_up));
    // It stays at the surface: within 1 m of it from then on, with the actuators off.
    let after: Vec<_> = run.trace.iter().filter(|(t, _, _)| *t > t_up + 0.011).collect();
    let deepest = after.iter().map(|(_, z, _)| *z).fold(f64::NEG_INFINITY, f64::max);
    println!("deepest after surfacing: {deepest:.3} m");
    assert!(deepest < 1.0, "sank to {deepest} m");
    assert!(after.iter().all(|(_, _, c)| *c == 0.0));
    others_converge(&run, "surface");
}

#[test]
fn the_policy_defaults_to_coast_is_not_serialized_then_and_is_checked() {
    let mut doc: Value = serde_json::to_value(trapped_scenario("coast")).unwrap();
    assert!(doc["control"]["trapped"].get("policy").is_none(), "{}", doc["control"]["trapped"]);
    let mut differentiated = doc.clone();
    differentiated["control"]["trapped"]["policy"] = json!("replan");
    differentiated["control"]["derivatives"] = json!("differentiated");
    let e = scenario_from_json(&differentiated.to_string(), &Limits::default()).unwrap_err();
    assert!(e.to_string().contains("control.trapped.policy"), "{e}");
    doc["control"]["trapped"]["policy"] = json!("replan_later");
    let e = scenario_from_json(&doc.to_string(), &Limits::default()).unwrap_err();
    assert!(e.to_string().contains("control.trapped.policy"), "{e}");
}

#[test]
fn a_trapped_vehicle_is_led_around_the_wall_and_back_under_replan() {
    let run = fly("replan");
    let f = run.summary.vehicles[1].formation.as_ref().unwrap();
    let t_trap = f.trapped_s.expect("trapped_s");
    let t_back = f.rejoined_s.expect("rejoined_s");
    println!(
        "trapped at {t_trap:.2} s, rejoined at {t_back:.2} s, final |r_e − c| {:.4} m, \
         min clearance {:?}",
        f.final_range_error_m, f.min_clearance_m
    );
    assert!(!f.trapped && !f.collided, "{f:?}");
    assert!(t_back > t_trap);
    assert!(
        run.events.iter().any(|(t, v, k)| *v == 1 && *k == EventKind::Rejoined && *t == t_back)
    );
    // Back in formation in the last motion segment (the helix from 120 s): converged by its end.
    let back = f.reconverged_s.last().copied().flatten();
    println!("vehicle 1 converged {back:?} s into the last motion segment");
    assert!(back.is_some(), "vehicle 1 never back in formation");
    assert!(
        f.final_theta_le_rad.abs() < 1f64.to_radians()
            && f.final_psi_le_rad.abs() < 1f64.to_radians()
    );
    assert!(f.final_range_error_m.abs() < 0.05, "vehicle 1: {}", f.final_range_error_m);
    others_converge(&run, "replan");
}
