//! The shared acoustic channel (README, "The acoustic channel"): TDMA slots, propagation delay
//! from the surface vessel, and packet loss, on top of the link's period and latency. Timing is
//! checked step by step against hand computation; loss against its probability (5 standard
//! errors), its seeding and its independence from the fix noise; and the formation against
//! the channel the issue names (TDMA slots of 0.5 s, 20 % loss) with 4 and 16 vehicles.

mod common;

use serde_json::{Value, json};
use shoal::sim::scenario::{Limits, Scenario, preset, scenario_from_json};
use shoal::sim::world::{EventKind, World};

/// `paper-no-obstacles` with `link` as `disturbances.acoustic_link` (plus `extra`
/// disturbances), `copies` times side by side (4 · copies vehicles), for `duration_s`.
fn scenario(
    link: Value,
    extra: Value,
    copies: usize,
    duration_s: f64,
    edit: &dyn Fn(&mut Value),
) -> Scenario {
    let mut doc = serde_json::to_value(preset("paper-no-obstacles").unwrap()).unwrap();
    doc["duration_s"] = json!(duration_s);
    let vehicles = doc["vehicles"].as_array().unwrap().clone();
    let leaders = doc["structure"]["leaders_m"].as_array().unwrap().clone();
    let (mut vs, mut ls) = (Vec::new(), Vec::new());
    for k in 0..copies {
        let east = 40.0 * k as f64;
        for (v, l) in vehicles.iter().zip(&leaders) {
            let mut v = v.clone();
            let y = v["initial"]["position_m"][1].as_f64().unwrap();
            v["initial"]["position_m"][1] = json!(y + east);
            vs.push(v);
            let mut l = l.clone();
            l[1] = json!(l[1].as_f64().unwrap() + east);
            ls.push(l);
        }
    }
    doc["vehicles"] = json!(vs);
    doc["structure"]["leaders_m"] = json!(ls);
    let mut d = extra;
    d["acoustic_link"] = link;
    doc["disturbances"] = d;
    edit(&mut doc);
    scenario_from_json(&doc.to_string(), &Limits::default()).expect("a valid document")
}

fn no_edit(_: &mut Value) {}

/// TDMA: with 4 vehicles, `period_s` 0.5 and `slot_s` 0.5, each vehicle's update period is
/// 4 · 0.5 = 2 s and vehicle i is sampled at i · 0.5 + 2k s; with `period_s` 5 the period
/// (5 s > 2 s) rules and the slots only stagger the vehicles.
#[test]
fn tdma_serves_the_vehicles_in_turn() {
    for (period, cycle) in [(0.5, 2.0), (5.0, 5.0)] {
        let link = json!({"period_s": period, "slot_s": 0.5});
        // Held for 2–5 s, the paper's leaders drive vehicle 2 past the pitch bound in its
        // opening dive; predicted along the plan they do not (the timing is the same).
        let predict = |d: &mut Value| d["control"]["leader_prediction"] = json!("motion_plan");
        let s = scenario(link, json!({}), 1, 30.0, &predict);
        let mut world = World::new(&s, &Limits::default()).unwrap();
        let mut taken: Vec<Vec<f64>> = vec![Vec::new(); 4];
        while !world.is_done() {
            world.step().unwrap();
            for (i, seen) in taken.iter_mut().enumerate() {
                let t = world.navigation(i).unwrap().sample_taken_s;
                if seen.last() != Some(&t) {
                    seen.push(t);
                }
            }
        }
        for (i, seen) in taken.iter().enumerate() {
            // The launch sample, then one per slot: i · 0.5 + k · cycle (k ≥ 0, > 0 at i = 0).
            let first = if i == 0 { cycle } else { 0.5 * i as f64 };
            let want: Vec<f64> = std::iter::once(0.0)
                .chain((0..).map(|k| first + cycle * k as f64).take_while(|t| *t <= 30.0 + 1e-9))
                .collect();
            let close = seen.len() == want.len()
                && seen.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-9);
            assert!(close, "period {period}: vehicle {i} got samples of {seen:?}, want {want:?}");
        }
    }
}

/// Propagation: a vessel fixed 1500 m north of the start, c = 1500 m/s: the sample taken at
/// t = 10 s reaches vehicle 0 at the first step at or after 10 + L + r(10)/c, r its range then.
#[test]
fn a_sample_arrives_after_the_latency_plus_the_range_over_the_speed_of_sound() {
    for c in [1500.0, 750.0] {
        let link = json!({"period_s": 10, "latency_s": 0.2, "sound_speed_mps": c,
                          "vessel": {"position_m": [1555.0, 1.0, 0.0]}});
        let s = scenario(link, json!({}), 1, 14.0, &no_edit);
        let mut world = World::new(&s, &Limits::default()).unwrap();
        let mut range_at_10 = None;
        let mut arrived_at = None;
        while !world.is_done() {
            world.step().unwrap();
            let f = world.frame();
            if (f.t_s - 10.0).abs() < 1e-9 {
                let p = f.vehicles[0].state.eta;
                range_at_10 =
                    Some(((p[0] - 1555.0).powi(2) + (p[1] - 1.0).powi(2) + p[2].powi(2)).sqrt());
            }
            if arrived_at.is_none() && world.navigation(0).unwrap().sample_taken_s == 10.0 {
                arrived_at = Some(f.t_s);
            }
        }
        let r = range_at_10.unwrap();
        let due = 10.0 + 0.2 + r / c;
        let want = (due / 0.01 - 1e-9).ceil() * 0.01;
        let got = arrived_at.expect("the sample arrived");
        assert!((got - want).abs() < 1e-6, "c = {c}: arrived at {got} s, due {due} s");
        assert!(r / c > 0.5, "the test exercises a real delay ({} s)", r / c);
    }
}

/// Loss: the lost fraction is p within 5 standard errors, the summary and the events count
/// the same losses, the draws are the seed's, and turning loss on leaves the fix-noise draws
/// as they were (every sample received in both runs carries the same noise, fix − truth).
#[test]
fn packets_are_lost_with_their_probability_and_their_own_draws() {
    let run = |seed: u64, loss: f64| {
        let link = json!({"period_s": 0.1, "loss_probability": loss});
        let extra = json!({"seed": seed, "position_fix": {"std_m": 0.5}});
        let s = scenario(link, extra, 1, 100.0, &no_edit);
        let mut world = World::new(&s, &Limits::default()).unwrap();
        let mut fixes = std::collections::BTreeMap::new();
        let mut events = 0u64;
        while !world.is_done() {
            world.step().unwrap();
            events += world
                .events()
                .iter()
                .filter(|e| e.kind == EventKind::PacketLost && e.step == world.frame().step)
                .count() as u64;
            for i in 0..4 {
                let n = world.navigation(i).unwrap();
                let noise = n.fix_m - n.fix_true_m;
                fixes.insert((i, (n.sample_taken_s * 100.0).round() as i64), noise);
            }
        }
        let link = world.summary().link.unwrap();
        (link.packets_sent, link.packets_lost, events, fixes)
    };
    let (sent, lost, events, lossy_fixes) = run(3, 0.2);
    assert_eq!(sent, 4 * 1000, "4 vehicles × 100 s / 0.1 s");
    assert_eq!(events, lost, "one packet_lost event per lost sample");
    let p_hat = lost as f64 / sent as f64;
    let se = (0.2f64 * 0.8 / sent as f64).sqrt();
    assert!((p_hat - 0.2).abs() < 5.0 * se, "lost {p_hat} of the packets");
    assert_eq!(run(3, 0.2).1, lost, "same seed, same losses");
    assert_ne!(run(4, 0.2).1, lost, "another seed, other losses");
    let (_, none_lost, _, clean_fixes) = run(3, 0.0);
    assert_eq!(none_lost, 0);
    let mut shared = 0;
    for (key, fix) in &lossy_fixes {
        if let Some(clean) = clean_fixes.get(key) {
            // (p + σn) − p: the same draw, up to the rounding of the position it was added to.
            let off = (fix - clean).amax();
            assert!(off < 1e-12, "sample {key:?}: loss changed the fix-noise draw by {off}");
            shared += 1;
        }
    }
    assert!(shared > 2000, "only {shared} samples compared");
}

/// The channel: TDMA slots of 0.5 s (update period n · 0.5 s: 2 s for 4 vehicles, 8 s
/// for 16) and 20 % loss. Each vehicle's true worst |r_e − c| over 250–300 s, per
/// `leader_prediction`; with `motion_plan` the formation converges as without a link (below
/// 0.01 m: measured 0.001 m, README), and the summary counts the losses. `extrapolate` and
/// `none` are printed for README's table (a sample held up to 8 s, or more after a loss, on a
/// turning leader: tens of metres, or a diverging opening dive) and asserted only to be worse.
#[test]
fn the_formation_converges_through_a_shared_lossy_channel() {
    for copies in [1, 4] {
        let n = 4 * copies;
        let mut worst_by_mode = Vec::new();
        for mode in ["motion_plan", "extrapolate", "none"] {
            let link = json!({"period_s": 0.5, "slot_s": 0.5, "loss_probability": 0.2});
            let predict = |d: &mut Value| d["control"]["leader_prediction"] = json!(mode);
            let s = scenario(link, json!({"seed": 11}), copies, 300.0, &predict);
            let mut world = World::new(&s, &Limits::default()).unwrap();
            let mut worst = 0.0f64;
            let mut failed = None;
            while !world.is_done() {
                if let Err(e) = world.step() {
                    failed = Some(e.to_string());
                    break;
                }
                if world.frame().t_s >= 250.0 {
                    for v in &world.frame().vehicles {
                        worst = worst.max(v.formation.unwrap().range_error_m.abs());
                    }
                }
            }
            let link = world.summary().link.unwrap();
            println!(
                "{n} vehicles, TDMA 0.5 s, 20 % loss, {mode}: worst |r_e − c| over 250–300 s \
                 {worst:.4} m; {} of {} packets lost{}",
                link.packets_lost,
                link.packets_sent,
                failed.as_ref().map(|f| format!("; failed: {f}")).unwrap_or_default()
            );
            if mode == "motion_plan" {
                assert!(failed.is_none(), "{n} vehicles: {failed:?}");
                assert!(worst < 0.01, "{n} vehicles: {worst} m");
                let share = link.packets_lost as f64 / link.packets_sent as f64;
                assert!((0.1..0.3).contains(&share), "{n} vehicles: {share} of packets lost");
            }
            worst_by_mode.push(if failed.is_some() { f64::INFINITY } else { worst });
        }
        assert!(worst_by_mode[1] > worst_by_mode[0] && worst_by_mode[2] > worst_by_mode[0]);
    }
}

/// A sweep whose base has a link varies the channel by path and ends its rows with the link's
/// counts: `packets_sent, packets_lost` (then `reason`); p = 0 loses none, p = 0.5 about half.
#[test]
fn a_sweep_of_the_channel_counts_the_packets() {
    let link = json!({"period_s": 0.1, "slot_s": 0.1, "loss_probability": 0.0});
    let base = scenario(link, json!({"seed": 2}), 1, 20.0, &no_edit);
    let sweep = json!({"base": base, "vary": [
        {"path": "disturbances.acoustic_link.loss_probability", "values": [0.0, 0.5]},
        {"path": "disturbances.acoustic_link.slot_s", "values": [0.1, 0.2]}]});
    let dir = std::env::temp_dir().join(format!("shoal-channel-sweep-{}", std::process::id()));
    let text = common::cli_sweep_csv(&sweep, &dir);
    std::fs::remove_dir_all(&dir).ok();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[header.len() - 3..], ["packets_sent", "packets_lost", "reason"]);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 4);
    let k = header.len() - 3;
    for row in &rows {
        let (p, slot): (f64, f64) = (row[1].parse().unwrap(), row[2].parse().unwrap());
        let (sent, lost): (f64, f64) = (row[k].parse().unwrap(), row[k + 1].parse().unwrap());
        // 4 vehicles, 20 s, each served every 4 · slot (> period 0.1 s).
        let per_vehicle = (20.0 / (4.0 * slot)).floor();
        assert!((sent - 4.0 * per_vehicle).abs() <= 4.0, "slot {slot}: {sent} sent");
        if p == 0.0 {
            assert_eq!(lost, 0.0);
        } else {
            let se = (0.25 / sent).sqrt();
            assert!((lost / sent - 0.5).abs() < 5.0 * se, "p 0.5: {lost} of {sent}");
        }
    }
}

/// A sweep varies a mode by its names (`values` of strings): `control.leader_prediction` over
/// a link with 1 s latency. The CSV shows each variant's name; predicting with the motion plan
/// takes the trailing error of `none` (u_ld (L + T/2) ≈ 3.1 m) to millimetres.
#[test]
fn a_sweep_varies_the_prediction_mode_by_name() {
    let link = json!({"period_s": 0.1, "latency_s": 1.0});
    let base = scenario(link, json!({"seed": 3}), 1, 300.0, &no_edit);
    let sweep = json!({"base": base, "vary": [
        {"path": "control.leader_prediction", "values": ["none", "motion_plan", "extrapolate"]}]});
    let dir = std::env::temp_dir().join(format!("shoal-mode-sweep-{}", std::process::id()));
    let text = common::cli_sweep_csv(&sweep, &dir);
    std::fs::remove_dir_all(&dir).ok();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[1], "control.leader_prediction");
    let worst = header.iter().position(|h| *h == "max_abs_final_range_error_m").unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let modes: Vec<&str> = rows.iter().map(|r| r[1]).collect();
    assert_eq!(modes, ["none", "motion_plan", "extrapolate"]);
    let error: Vec<f64> = rows.iter().map(|r| r[worst].parse().unwrap()).collect();
    eprintln!("final range error by prediction mode at L = 1 s: {error:?}");
    assert!(error[0] > 2.5 && error[1] < 0.3 && error[2] < 0.3, "{error:?}");
}
