//! The operator, live (`world::operator`): each command changes the run at its step and nowhere
//! else, the formation copes (it reconverges, avoids, carries on without a recalled vehicle),
//! and a world fed the recorded commands is the same run, bit for bit.

use nalgebra::Vector3;
use serde_json::json;
use shoal::sim::scenario::{Limits, Scenario, preset};
use shoal::sim::world::{EventKind, Frame, OperatorCommand, Summary, World, parse_operator};

const DEG: f64 = std::f64::consts::PI / 180.0;

fn paper() -> Scenario {
    preset("paper-no-obstacles").unwrap()
}

fn world(s: &Scenario) -> World {
    World::new(s, &Limits::default()).unwrap()
}

fn command(json: serde_json::Value) -> (OperatorCommand, Option<f64>) {
    parse_operator(&json.to_string()).unwrap()
}

/// Steps `w` to step `step` (or its end), keeping every frame and the operator events.
fn step_to(w: &mut World, step: u64, frames: &mut Vec<Frame>, events: &mut Vec<(u64, EventKind)>) {
    while w.frame().step < step && !w.is_done() {
        w.step().unwrap();
        frames.push(w.frame().clone());
        events.extend(w.events().iter().map(|e| (e.step, e.kind.clone())));
    }
}

fn fly(
    s: &Scenario,
    commands: &[(f64, serde_json::Value)],
) -> (Vec<Frame>, Vec<(u64, EventKind)>, Summary, World) {
    let mut w = world(s);
    let (mut frames, mut events) = (vec![w.frame().clone()], Vec::new());
    for (at, c) in commands {
        let step = (at / s.dt_s).round() as u64;
        step_to(&mut w, step, &mut frames, &mut events);
        let (c, at_s) = command(c.clone());
        w.schedule_operator(c, at_s).unwrap();
    }
    step_to(&mut w, u64::MAX, &mut frames, &mut events);
    let summary = w.summary();
    (frames, events, summary, w)
}

fn formation(summary: &Summary, i: usize) -> &shoal::sim::world::FormationSummary {
    summary.vehicles[i].formation.as_ref().unwrap()
}

fn converged(summary: &Summary, i: usize) -> bool {
    let f = formation(summary, i);
    f.final_range_error_m.abs() < 0.1
        && f.final_psi_le_rad.abs() < DEG
        && f.final_theta_le_rad.abs() < DEG
}

#[test]
fn set_node_moves_one_leader_by_the_offset_at_its_step_and_the_vehicle_follows() {
    let s = paper();
    let (base, _, base_summary, _) = fly(&s, &[]);
    let (frames, events, summary, _) = fly(
        &s,
        &[(100.0, json!({"type": "set_node", "vehicle": 1, "offset_m": [0.0, 12.0, -7.5]}))],
    );
    // The offset is from the leaders' centroid at t = 0.
    let leaders = &s.structure.as_ref().unwrap().leaders_m;
    let centroid = leaders.iter().map(|l| Vector3::from(*l)).sum::<Vector3<f64>>() / 4.0;
    let moved = Vector3::new(0.0, 12.0, -7.5) - (Vector3::from(leaders[1]) - centroid);
    let k = 10_001; // "the next step" after 100 s
    assert_eq!(events.iter().filter(|(_, e)| matches!(e, EventKind::Operator { .. })).count(), 1);
    assert_eq!(events.iter().find(|(_, e)| matches!(e, EventKind::Operator { .. })).unwrap().0, k);
    assert_eq!(frames[..k as usize], base[..k as usize], "nothing changes before its step");
    for at in [k as usize, k as usize + 5000] {
        for i in 0..4 {
            let (a, b) = (
                frames[at].vehicles[i].formation.unwrap(),
                base[at].vehicles[i].formation.unwrap(),
            );
            let d = Vector3::from(a.leader_m) - Vector3::from(b.leader_m);
            let want = if i == 1 { moved } else { Vector3::zeros() };
            assert!((d - want).norm() < 1e-9, "vehicle {i} at step {at}: leader moved by {d:?}");
        }
    }
    // The jump is a new initial error: vehicle 1 closes it; the others never noticed.
    let jump = frames[k as usize].vehicles[1].formation.unwrap().range_error_m;
    assert!(jump.abs() > 5.0);
    let last_out = frames
        .iter()
        .rposition(|f| f.vehicles[1].formation.unwrap().range_error_m.abs() >= 0.1)
        .unwrap();
    eprintln!(
        "set_node: |r_e - c| = {:.2} m at the jump, below 0.1 m for good {:.2} s later",
        jump.abs(),
        frames[last_out + 1].t_s - 100.01
    );
    for i in 0..4 {
        assert!(converged(&summary, i), "vehicle {i}: {:?}", formation(&summary, i));
    }
    assert_eq!(
        formation(&summary, 0).final_range_error_m,
        formation(&base_summary, 0).final_range_error_m
    );
}

#[test]
fn append_motion_replaces_the_plan_from_its_step_and_the_formation_reconverges() {
    let s = paper();
    let (frames, _, summary, _) = fly(
        &s,
        &[(10.0, json!({"type": "append_motion", "speed_mps": 2.0, "yaw_deg": 90, "at_s": 60.0}))],
    );
    let at = |t: f64| &frames[(t / s.dt_s).round() as usize];
    for i in 0..4 {
        let before = at(59.99).vehicles[i].formation.unwrap();
        let after = at(60.0).vehicles[i].formation.unwrap();
        assert_eq!((before.leader_u_mps, before.leader_psi_rad), (3.0, 0.0));
        assert_eq!(after.leader_u_mps, 2.0);
        assert!((after.leader_psi_rad - 90.0 * DEG).abs() < 1e-12);
        // The helix the document planned from 120 s is gone: still level, still due east.
        let late = at(250.0).vehicles[i].formation.unwrap();
        assert_eq!(late.leader_theta_rad, 0.0);
        assert!((late.leader_psi_rad - 90.0 * DEG).abs() < 1e-12);
        // The leader's path is continuous through the switch (at most one step's travel).
        let d = Vector3::from(after.leader_m) - Vector3::from(before.leader_m);
        assert!(d.norm() < 3.0 * s.dt_s + 1e-9, "vehicle {i}: leader jumped {d:?}");
        assert!(converged(&summary, i), "vehicle {i}: {:?}", formation(&summary, i));
    }
    // The summary knows the segment: a reconvergence time for it, none for the dropped helix.
    let f = formation(&summary, 0);
    assert_eq!(f.reconverged_s.len(), 1, "{:?}", f.reconverged_s);
    assert!(f.reconverged_s[0].is_some_and(|t| t > 0.0 && t < 120.0), "{:?}", f.reconverged_s);
    eprintln!(
        "append_motion at 60 s: vehicle 0 converged again {:.2} s later",
        f.reconverged_s[0].unwrap()
    );
}

#[test]
fn recall_brings_the_vehicle_to_the_surface_while_the_others_carry_on() {
    let s = paper();
    let (frames, events, summary, _) = fly(&s, &[(100.0, json!({"type": "recall", "vehicle": 2}))]);
    let f2 = formation(&summary, 2);
    assert_eq!(f2.recalled_s, Some(100.01));
    let surfaced = f2.surfaced_s.expect("it surfaces");
    eprintln!("recalled at 100.01 s, surfaced at {surfaced:.2} s");
    assert!(surfaced > 100.01 && surfaced < 200.0, "surfaced at {surfaced}");
    assert!(events.iter().any(|(_, e)| matches!(e, EventKind::Surfaced)));
    let after = (surfaced / s.dt_s).round() as usize;
    let deepest =
        frames[after..].iter().map(|f| f.vehicles[2].state.eta[2]).fold(f64::MIN, f64::max);
    assert!(deepest <= 0.5, "stays at the surface: deepest {deepest} m after surfacing");
    // From its recall its commands are the autopilot's, then nothing.
    let last = frames.last().unwrap();
    assert_eq!(last.vehicles[2].command.thrust_n, 0.0);
    for i in [0, 1, 3] {
        assert!(converged(&summary, i), "vehicle {i}: {:?}", formation(&summary, i));
    }
}

#[test]
fn an_added_obstacle_is_sensed_and_avoided_and_a_removed_one_is_gone() {
    // The potential's weight of `paper-fig1-avoid` (the paper's 0.015 lets a vehicle through).
    let mut s = paper();
    if let shoal::sim::control::Control::Formation(f) = &mut s.control {
        f.gains.gamma_gamma = 15.0;
    }
    let (base, _, _, _) = fly(&s, &[]);
    // On vehicle 0's converged track at 80 s, 1 m to its side (not dead ahead: the potential's
    // symmetric case); added at 40 s, removed at 110 s.
    let on_track = base[8000].vehicles[0].state.eta;
    let centre = [on_track[0], on_track[1] + 1.0, on_track[2]];
    let (frames, events, summary, _) = fly(
        &s,
        &[
            (
                40.0,
                json!({"type": "add_obstacle", "obstacle": {"sphere": {"center_m": centre, "radius_m": 3.0}}}),
            ),
            (90.0, json!({"type": "remove_obstacle", "obstacle": 0, "at_s": 110.0})),
        ],
    );
    assert!(
        events.iter().any(|(_, e)| matches!(e, EventKind::ObstacleDetected { obstacle: 0 })),
        "vehicle 0's sonar finds it"
    );
    let min = formation(&summary, 0).min_clearance_m[0];
    eprintln!("added obstacle: vehicle 0's least clearance {min:.2} m");
    assert!(min > 0.5, "vehicle 0 kept clear: least clearance {min} m");
    let passing = frames[7000..9000].iter().map(|f| f.vehicles[0].formation.unwrap().clearance_m);
    assert!(passing.fold(f64::INFINITY, f64::min) < 10.0, "it passed close by");
    // Absent before its step and after its removal.
    assert!(frames[4000].vehicles[0].formation.unwrap().clearance_m.is_infinite());
    assert!(frames[4001].vehicles[0].formation.unwrap().clearance_m.is_finite());
    assert!(
        frames[11_000..].iter().all(|f| f.vehicles.iter().all(|v| v
            .formation
            .unwrap()
            .clearance_m
            .is_infinite()))
    );
    for i in 0..4 {
        assert!(converged(&summary, i), "vehicle {i}: {:?}", formation(&summary, i));
    }
}

#[test]
fn a_world_fed_the_recorded_commands_is_the_same_run_bit_for_bit() {
    let mut s = paper();
    s.duration_s = 200.0;
    let commands = [
        (20.0, json!({"type": "set_node", "vehicle": 3, "offset_m": [-20.0, 5.0, 6.0]})),
        (
            30.0,
            json!({"type": "add_obstacle", "obstacle": {"cylinder": {"center_m": [300.0, 40.0], "radius_m": 4.0}}}),
        ),
        (
            30.0,
            json!({"type": "append_motion", "speed_mps": 2.5, "yaw_rate_dps": 1.0, "at_s": 95.5}),
        ),
        (50.0, json!({"type": "recall", "vehicle": 0, "at_s": 130.0})),
        (60.0, json!({"type": "remove_obstacle", "obstacle": 0, "at_s": 70.0})),
    ];
    let (frames, _, summary, w) = fly(&s, &commands);
    let log = w.operator_log().to_vec();
    assert_eq!(log.iter().map(|r| r.step).collect::<Vec<_>>(), [2001, 3001, 9550, 13_000, 7000]);
    let mut again = world(&s);
    for r in &log {
        again.replay_operator(r).unwrap();
    }
    let mut replayed = vec![again.frame().clone()];
    step_to(&mut again, u64::MAX, &mut replayed, &mut Vec::new());
    assert_eq!(replayed.len(), frames.len());
    assert!(replayed == frames, "every frame equal");
    assert_eq!(again.summary(), summary);
    assert_eq!(again.operator_log(), &log[..]);
}

#[test]
fn commands_out_of_place_are_refused_with_their_paths() {
    let s = paper();
    let mut w = world(&s);
    for _ in 0..500 {
        w.step().unwrap();
    }
    let refuse = |w: &mut World, c: serde_json::Value| {
        let (c, at) = command(c);
        w.schedule_operator(c, at).unwrap_err().errors[0].path.clone()
    };
    assert_eq!(refuse(&mut w, json!({"type": "recall", "vehicle": 1, "at_s": 4.0})), "at_s");
    assert_eq!(refuse(&mut w, json!({"type": "recall", "vehicle": 1, "at_s": 5.0})), "at_s");
    assert_eq!(refuse(&mut w, json!({"type": "recall", "vehicle": 1, "at_s": 301.0})), "at_s");
    assert_eq!(refuse(&mut w, json!({"type": "recall", "vehicle": 4})), "vehicle");
    assert_eq!(refuse(&mut w, json!({"type": "remove_obstacle", "obstacle": 0})), "obstacle");
    assert_eq!(refuse(&mut w, json!({"type": "append_motion", "speed_mps": -1})), "speed_mps");
    // The first step after 5 s is taken; the log holds only what was taken.
    let (c, at) = command(json!({"type": "recall", "vehicle": 1, "at_s": 5.001}));
    assert_eq!(w.schedule_operator(c, at).unwrap().step, 501);
    assert_eq!(w.operator_log().len(), 1);
    assert!(w.unschedule_last_operator());
    assert!(w.operator_log().is_empty());
    // Open loop: no formation to command.
    let mut open = world(&preset("remus-turn").unwrap());
    assert_eq!(refuse(&mut open, json!({"type": "recall", "vehicle": 0})), "type");
}

/// Under outside control with a structure (here the autopilot's schedule) the observer holds
/// the leaders and the obstacles: `set_node` and `add_obstacle` change what the frames (and an
/// external controller's observations) show; `recall` is refused, the controller flies the
/// vehicles.
#[test]
fn under_outside_control_the_structure_and_obstacles_take_commands_but_recall_does_not() {
    let mut doc = serde_json::to_value(paper()).unwrap();
    doc["duration_s"] = json!(20.0);
    doc["control"] = json!({"kind": "autopilot", "schedule": [
        {"from_s": 0, "speed_mps": 1.5, "depth_m": 10, "heading_deg": 0}]});
    let s = shoal::sim::scenario::scenario_from_json(&doc.to_string(), &Limits::default()).unwrap();
    let mut w = world(&s);
    for _ in 0..100 {
        w.step().unwrap();
    }
    let (c, at) = command(json!({"type": "recall", "vehicle": 0}));
    assert_eq!(w.schedule_operator(c, at).unwrap_err().errors[0].path, "type");
    let before = w.frame().vehicles[2].formation.unwrap().leader_m;
    let (c, at) = command(json!({"type": "set_node", "vehicle": 2, "offset_m": [0.0, 0.0, 0.0]}));
    w.schedule_operator(c, at).unwrap();
    let p = w.frame().vehicles[0].state.eta;
    let sphere = json!({"sphere": {"center_m": [p[0] + 20.0, p[1], p[2]], "radius_m": 2.0}});
    let (c, at) = command(json!({"type": "add_obstacle", "obstacle": sphere}));
    assert_eq!(w.schedule_operator(c, at).unwrap().obstacle, Some(0));
    w.step().unwrap();
    let after = w.frame().vehicles[2].formation.unwrap();
    // The leaders' centroid at t = 0 is the reference point: vehicle 2's leader moved onto it.
    let leaders = &s.structure.as_ref().unwrap().leaders_m;
    let centroid = leaders.iter().map(|l| Vector3::from(*l)).sum::<Vector3<f64>>() / 4.0;
    let moved = Vector3::from(after.leader_m) - Vector3::from(before);
    let want = centroid - Vector3::from(leaders[2]);
    assert!((moved - want).norm() < 0.1, "moved {moved:?}, want {want:?} (plus one step's travel)");
    assert!(w.frame().vehicles[0].formation.unwrap().clearance_m.is_finite());
    assert!(w.events().iter().any(|e| matches!(e.kind, EventKind::Operator { .. })));
}
