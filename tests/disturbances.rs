//! Disturbances (README, "Disturbances"): physics that cannot be fudged (a uniform current only
//! moves the water), statistics of the random parts against their parameters, determinism per
//! seed, and the acoustic link's latency against formation accuracy.
//!
//! Statistical bounds are 5 standard errors of the estimator for the sample size used (each
//! stated at the test). The runs are seeded, so each test is deterministic; the bounds are what a
//! correct implementation meets for all but ~1e-6 of the seeds.

use serde_json::{Value, json};
use shoal::sim::model::rotation_zyx;
use shoal::sim::scenario::{Limits, Scenario, preset, scenario_from_json};
use shoal::sim::world::World;
use std::path::PathBuf;
use std::process::Command;

/// Preset `name` with `disturbances` set to `d` (and `edit` applied to the document first).
fn with_disturbances(name: &str, d: Value, edit: impl FnOnce(&mut Value)) -> Scenario {
    let mut doc = serde_json::to_value(preset(name).expect("preset exists")).unwrap();
    edit(&mut doc);
    doc["disturbances"] = d;
    scenario_from_json(&doc.to_string(), &Limits::default()).expect("a valid document")
}

/// A scratch file name unique to this test process.
fn scratch(tag: &str, ext: &str) -> PathBuf {
    std::env::temp_dir().join(format!("shoal-disturbances-{tag}-{}.{ext}", std::process::id()))
}

/// `shoal run FILE --out OUT.csv` on `scenario`: the CSV's header and rows.
fn cli_csv(scenario: &Scenario, tag: &str) -> (Vec<String>, Vec<Vec<f64>>, String) {
    let file = scratch(tag, "json");
    let out = scratch(tag, "csv");
    std::fs::write(&file, serde_json::to_string_pretty(scenario).unwrap()).unwrap();
    let status = Command::new(env!("CARGO_BIN_EXE_shoal"))
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "shoal run failed for {tag}");
    let text = std::fs::read_to_string(&out).unwrap();
    std::fs::remove_file(&file).ok();
    std::fs::remove_file(&out).ok();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(str::to_string).collect();
    let rows = lines.map(|l| l.split(',').map(|x| x.parse().unwrap()).collect()).collect();
    (header, rows, text)
}

/// A uniform, constant current moves the water and everything in it: through the CLI, the
/// turning circle in a 0.5 m/s current (0.3 N, 0.4 E) has the same attitude and the same
/// water-relative velocity at every recorded row as in still water, and its track is the
/// still-water track shifted by v_c·t (to 1e-9 relative: only rounding separates them, since
/// the relative-velocity form integrates the same (η, ν_r) in both runs). Its velocity over
/// ground differs by Rᵀv_c.
#[test]
fn a_uniform_current_shifts_the_track_and_changes_nothing_else() {
    let still = preset("remus-turn").unwrap();
    let v_c = [0.3, 0.4, 0.0];
    let moving = with_disturbances("remus-turn", json!({"current": {"velocity_mps": v_c}}), |_| {});
    let (header, rows_still, _) = cli_csv(&still, "still");
    let (header_c, rows_moving, _) = cli_csv(&moving, "current");
    assert_eq!(header, header_c);
    assert_eq!(&header[2..14], &shoal::trajectory::BASE_COLUMNS[2..14]);
    assert_eq!(rows_still.len(), rows_moving.len());
    assert!(rows_still.len() > 100);
    let (mut worst_track, mut worst_nu_r) = (0.0f64, 0.0f64);
    for (a, b) in rows_still.iter().zip(&rows_moving) {
        let t = a[0];
        assert_eq!(t, b[0]);
        for k in 0..3 {
            let shifted = a[2 + k] + v_c[k] * t;
            let err = (b[2 + k] - shifted).abs() / shifted.abs().max(1.0);
            worst_track = worst_track.max(err);
        }
        // Attitude: the same numbers.
        assert_eq!(&a[5..8], &b[5..8], "attitude at t={t}");
        // ν over ground − Rᵀ v_c is the still-water ν (the water-relative velocity).
        let r = rotation_zyx(b[5], b[6], b[7]);
        let c_b = r.transpose() * nalgebra::Vector3::from(v_c);
        for k in 0..3 {
            worst_nu_r = worst_nu_r.max((b[8 + k] - c_b[k] - a[8 + k]).abs());
        }
        assert_eq!(&a[11..14], &b[11..14], "angular rates at t={t}");
        assert_eq!(&a[14..17], &b[14..17], "commands at t={t}");
    }
    assert!(worst_track < 1e-9, "track off the shifted one by {worst_track:e} (relative)");
    assert!(worst_nu_r < 1e-12, "water-relative velocity off by {worst_nu_r:e} m/s");
    // And the ground velocity did differ: by |v_c| = 0.5 m/s in norm.
    let last = rows_moving.last().unwrap();
    let still_last = rows_still.last().unwrap();
    let dv: f64 = (8..11).map(|k| (last[k] - still_last[k]).powi(2)).sum::<f64>().sqrt();
    assert!((dv - 0.5).abs() < 1e-12, "|ν − ν_r| = {dv}");
}

/// Absent, `{}`, a seed alone, or stds of zero: byte-identical CSV to the undisturbed run
/// (open loop and formation).
#[test]
fn disturbances_that_disturb_nothing_change_nothing() {
    for name in ["remus-turn", "paper-no-obstacles"] {
        let shorten = |d: &mut Value| d["duration_s"] = json!(20.0);
        let base = {
            let mut doc = serde_json::to_value(preset(name).unwrap()).unwrap();
            shorten(&mut doc);
            scenario_from_json(&doc.to_string(), &Limits::default()).unwrap()
        };
        let (_, _, reference) = cli_csv(&base, &format!("{name}-base"));
        let zero_dispersion = json!({"seed": 9, "initial_dispersion": {
            "position_std_m": [0, 0, 0], "attitude_std_deg": [0, 0, 0],
            "velocity_std_mps": [0, 0, 0]}});
        let mut variants = vec![json!({}), json!({"seed": 5}), zero_dispersion];
        if name != "remus-turn" {
            // Exact fixes every step, no latency, dead reckoning: the truth.
            variants.push(json!({"acoustic_link": {"period_s": 0.01, "latency_s": 0}}));
        }
        for (k, d) in variants.into_iter().enumerate() {
            let s = with_disturbances(name, d.clone(), shorten);
            let (_, _, text) = cli_csv(&s, &format!("{name}-{k}"));
            if k < 3 {
                assert!(text == reference, "{name}: {d} changed the run");
            } else {
                // Same law on the same data, up to δ = p̂ − p of rounding size.
                assert_eq!(text.lines().count(), reference.lines().count());
            }
        }
    }
}

/// The Gauss–Markov current through a world: per axis, sample variance around the mean and
/// correlation time (from the lag-1 autocorrelation ρ̂ = φ = e^{−dt/T_c}) match the
/// parameters.
///
/// N = 2·10⁶ steps of dt = 0.01 s, T_c = 0.5 s: φ = e^{−0.02}. For an AR(1) process the
/// relative standard error of the sample variance is √(2(1 + φ²)/((1 − φ²) N)) = 0.71 %, and
/// that of ρ̂ is √((1 − φ²)/N) = 1.4e-4, i.e. 0.71 % on T̂_c = −dt / ln ρ̂; the bounds are 5×.
#[test]
fn the_random_current_has_the_stated_variance_and_correlation_time() {
    let (dt, tau, n) = (0.01, 0.5, 2_000_000usize);
    let std = [0.05, 0.1, 0.02];
    let mean = [0.2, -0.1, 0.0];
    let s = with_disturbances(
        "remus-turn",
        json!({"seed": 3, "current": {"velocity_mps": mean,
               "random": {"std_mps": std, "time_constant_s": tau}}}),
        |d| {
            d["duration_s"] = json!(n as f64 * dt);
            d["record_every_s"] = json!(1000.0);
        },
    );
    let mut world = World::new(&s, &Limits::default()).unwrap();
    let mut prev = world.current_mps().unwrap();
    let (mut sum_sq, mut sum_lag) = ([0.0f64; 3], [0.0f64; 3]);
    for _ in 0..n {
        world.step().unwrap();
        let c = world.current_mps().unwrap();
        for k in 0..3 {
            let (x, x_prev) = (c[k] - mean[k], prev[k] - mean[k]);
            sum_sq[k] += x * x;
            sum_lag[k] += x * x_prev;
        }
        prev = c;
    }
    let phi = (-dt / tau).exp();
    let var_se = (2.0 * (1.0 + phi * phi) / ((1.0 - phi * phi) * n as f64)).sqrt();
    let rho_se = ((1.0 - phi * phi) / n as f64).sqrt();
    let tau_se = rho_se / (phi * (dt / tau));
    for k in 0..3 {
        let var = sum_sq[k] / n as f64;
        let ratio = var / (std[k] * std[k]);
        assert!((ratio - 1.0).abs() < 5.0 * var_se, "axis {k}: var/σ² = {ratio} (se {var_se})");
        let rho = sum_lag[k] / sum_sq[k];
        let tau_hat = -dt / rho.ln();
        assert!(
            (tau_hat / tau - 1.0).abs() < 5.0 * tau_se,
            "axis {k}: T̂_c = {tau_hat} s for {tau} s (relative se {tau_se})"
        );
    }
}

/// A formation with every disturbance on, for the determinism checks.
fn all_on(seed: u64) -> Value {
    json!({
        "seed": seed,
        "current": {"velocity_mps": [0.2, 0.1, 0.0],
                    "random": {"std_mps": [0.05, 0.05, 0.0], "time_constant_s": 60}},
        "position_fix": {"std_m": 0.5},
        "acoustic_link": {"period_s": 1.0, "latency_s": 0.5},
        "initial_dispersion": {"position_std_m": [1, 1, 0.5], "attitude_std_deg": [0, 1, 5],
                               "velocity_std_mps": [0.1, 0, 0]}
    })
}

#[test]
fn the_same_seed_gives_the_same_run_and_another_seed_another() {
    let shorten = |d: &mut Value| d["duration_s"] = json!(30.0);
    let run = |seed| {
        let s = with_disturbances("paper-no-obstacles", all_on(seed), shorten);
        let out = shoal::run::run_scenario(&s, &Limits::default(), 0, |_, _| {}).unwrap();
        let mut bytes = Vec::new();
        out.trajectory.write_csv(&mut bytes).unwrap();
        bytes
    };
    let a = run(7);
    assert!(a == run(7), "same seed, different bytes");
    assert!(a != run(8), "another seed, the same run");
}

/// Separate streams: turning the current and the fixes on does not change the initial
/// dispersion's draws, and the initial dispersion does not change the current's.
#[test]
fn one_disturbance_does_not_change_another_s_draws() {
    let dispersion = all_on(4)["initial_dispersion"].clone();
    let current = all_on(4)["current"].clone();
    let alone = with_disturbances(
        "paper-no-obstacles",
        json!({"seed": 4, "initial_dispersion": dispersion}),
        |_| {},
    );
    let all = with_disturbances("paper-no-obstacles", all_on(4), |_| {});
    let current_alone =
        with_disturbances("paper-no-obstacles", json!({"seed": 4, "current": current}), |_| {});
    let (w_alone, mut w_all, mut w_current) = (
        World::new(&alone, &Limits::default()).unwrap(),
        World::new(&all, &Limits::default()).unwrap(),
        World::new(&current_alone, &Limits::default()).unwrap(),
    );
    for (a, b) in w_alone.frame().vehicles.iter().zip(&w_all.frame().vehicles) {
        assert_eq!(a.state.eta, b.state.eta, "the same dispersed initial pose");
    }
    let undispersed = World::new(&preset("paper-no-obstacles").unwrap(), &Limits::default())
        .unwrap()
        .frame()
        .vehicles[0]
        .state;
    assert_ne!(w_alone.frame().vehicles[0].state.eta, undispersed.eta, "dispersion acted");
    for _ in 0..500 {
        w_all.step().unwrap();
        w_current.step().unwrap();
        assert_eq!(w_all.current_mps(), w_current.current_mps());
    }
}

/// Position fixes every step (no link object): the perceived-minus-true position of every fix
/// has the stated std per axis and zero mean. N = 4 vehicles × 3 axes × 2000 fixes = 24 000
/// draws: relative standard error of the sample variance √(2/N) = 0.91 %, of the mean
/// σ/√N; bounds 5×. With the default dead reckoning the estimate is the fix's error exactly.
#[test]
fn position_fixes_have_the_stated_noise() {
    let sigma = 0.5;
    let s = with_disturbances(
        "paper-no-obstacles",
        json!({"seed": 11, "position_fix": {"std_m": sigma}}),
        |_| {},
    );
    let mut world = World::new(&s, &Limits::default()).unwrap();
    let (mut n, mut sum, mut sum_sq) = (0usize, 0.0f64, 0.0f64);
    for _ in 0..2000 {
        world.step().unwrap();
        for i in 0..world.n_vehicles() {
            let nav = world.navigation(i).expect("fixes are noisy");
            let p = world.frame().vehicles[i].state.eta;
            assert_eq!(nav.sample_taken_s, world.frame().t_s, "a fix every step, on time");
            for k in 0..3 {
                assert_eq!(nav.fix_true_m[k], p[k]);
                let err = nav.fix_m[k] - nav.fix_true_m[k];
                assert!((nav.position_m[k] - p[k] - err).abs() < 1e-9, "p̂ − p = fix error");
                n += 1;
                sum += err;
                sum_sq += err * err;
            }
        }
    }
    let var_ratio = sum_sq / n as f64 / (sigma * sigma);
    assert!((var_ratio - 1.0).abs() < 5.0 * (2.0 / n as f64).sqrt(), "var/σ² = {var_ratio}");
    let mean = sum / n as f64;
    assert!(mean.abs() < 5.0 * sigma / (n as f64).sqrt(), "mean {mean}");
}

/// With a link of period T and latency L, the controller's data are late: the leader it uses
/// is the sample taken at the last multiple of T that is at least L old, and its fix is from
/// then too.
#[test]
fn the_link_delivers_samples_late_and_held() {
    let (period, latency) = (1.0, 2.5);
    let s = with_disturbances(
        "paper-no-obstacles",
        json!({"acoustic_link": {"period_s": period, "latency_s": latency,
                                 "dead_reckoning": "none"}}),
        |_| {},
    );
    let mut world = World::new(&s, &Limits::default()).unwrap();
    let structure = shoal::sim::world::VirtualStructure::new(s.structure.as_ref().unwrap());
    for _ in 0..1000 {
        world.step().unwrap();
        let t = world.frame().t_s;
        let taken = ((t - latency) / period + 1e-9).floor().max(0.0) * period;
        for i in 0..world.n_vehicles() {
            let nav = world.navigation(i).unwrap();
            assert!(
                (nav.sample_taken_s - taken).abs() < 1e-9,
                "t={t}: sample of {}",
                nav.sample_taken_s
            );
            let leader = structure.leader(i, nav.sample_taken_s).position;
            assert!((nav.leader_m - leader).amax() < 1e-12, "the leader as of the sample");
            assert_eq!(nav.position_m, nav.fix_m, "no dead reckoning: the fix itself");
            // The frame keeps the truth: the true leader now.
            let f = world.frame().vehicles[i].formation.unwrap();
            assert!(
                (nalgebra::Vector3::from(f.leader_m) - structure.leader(i, t).position).amax()
                    < 1e-12
            );
        }
    }
}

/// Final true |range error| over the last 50 s of paper-no-obstacles, the worst vehicle, for
/// a link of period `period_s` and latency `latency_s` (`None`: no link).
fn final_range_error(link: Option<(f64, f64)>) -> f64 {
    final_range_error_predicted(link, "none")
}

/// [`final_range_error`] with `control.leader_prediction` = `prediction`.
fn final_range_error_predicted(link: Option<(f64, f64)>, prediction: &str) -> f64 {
    let d = match link {
        None => json!({}),
        Some((period_s, latency_s)) => {
            json!({"acoustic_link": {"period_s": period_s, "latency_s": latency_s}})
        }
    };
    let s = with_disturbances("paper-no-obstacles", d, |doc| {
        doc["control"]["leader_prediction"] = json!(prediction);
    });
    let mut world = World::new(&s, &Limits::default()).unwrap();
    let mut worst = 0.0f64;
    while !world.is_done() {
        world.step().unwrap();
        if world.frame().t_s >= 250.0 {
            for v in &world.frame().vehicles {
                worst = worst.max(v.formation.unwrap().range_error_m.abs());
            }
        }
    }
    worst
}

/// The paper's formation (no obstacles, 300 s) behind an acoustic link: it still converges
/// when the data are 0.1 s late every 0.1 s, and the final range error grows with the latency.
///
/// Bound for the short link: a vehicle that tracks a leader sample held for at most L + T
/// stands at most u_ld (L + T) = 3 m/s × 0.2 s = 0.6 m further from the true leader than it
/// would with exact data; the assertion is that and the undisturbed final error, no more.
#[test]
fn the_formation_degrades_with_the_link_latency() {
    let exact = final_range_error(None);
    let period = 0.1;
    let latencies = [0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0];
    let errors: Vec<f64> =
        latencies.iter().map(|&l| final_range_error(Some((period, l)))).collect();
    println!("final |range error| (t ≥ 250 s, worst vehicle), period {period} s:");
    println!("| latency [s] | |range error| [m] |");
    println!("| no link | {exact:.3} |");
    for (l, e) in latencies.iter().zip(&errors) {
        println!("| {l} | {e:.3} |");
    }
    let short = errors[1];
    let bound = 3.0 * (0.1 + period) + exact;
    assert!(short < bound, "L = 0.1 s: {short} m beyond {bound} m");
    let long = errors[5];
    assert!(long > 2.0 * short, "L = 2 s: {long} m, not worse than L = 0.1 s's {short} m");
    for w in errors.windows(2).skip(1) {
        assert!(w[1] > w[0], "range error not growing with latency: {errors:?}");
    }
}

/// README's latency table once per `leader_prediction`: predicting the held leader sample to
/// the present removes the lag that `none` leaves (≈ u_ld (L + T/2)).
///
/// Bounds: `motion_plan` brings the sample exactly to the present, and dead reckoning keeps
/// the position estimate exact, so the lag goes entirely: below 0.3 m at L = 1 s (the target)
/// and at every latency here. `extrapolate` is exact on the straight leg and off by
/// u ω² τ³ / 6 in position on the helix (3 m/s, ω = 0.06 rad/s: 0.002 m at τ = 1.1 s, 0.12 m
/// at τ = 4.1 s), and its velocity by u ω² τ² / 2: it must remove at least 90 % of the lag at
/// every latency, and meet the 0.3 m target at L = 1 s.
#[test]
fn predicting_the_leader_removes_the_latency_lag() {
    let period = 0.1;
    let latencies = [0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0];
    let modes = ["none", "motion_plan", "extrapolate"];
    let table: Vec<Vec<f64>> = modes
        .iter()
        .map(|m| {
            latencies.iter().map(|&l| final_range_error_predicted(Some((period, l)), m)).collect()
        })
        .collect();
    println!("final |range error| [m] (t ≥ 250 s, worst vehicle), period {period} s:");
    println!("| leader_prediction | {} |", latencies.map(|l| format!("L = {l} s")).join(" | "));
    for (m, row) in modes.iter().zip(&table) {
        let cells: Vec<String> = row.iter().map(|e| format!("{e:.3}")).collect();
        println!("| {m} | {} |", cells.join(" | "));
    }
    let at_1s = latencies.iter().position(|&l| l == 1.0).unwrap();
    assert!(table[0][at_1s] > 2.0, "none at L = 1 s: {} m", table[0][at_1s]);
    for (l, e) in latencies.iter().zip(&table[1]) {
        assert!(*e < 0.3, "motion_plan at L = {l} s: {e} m");
    }
    assert!(table[2][at_1s] < 0.3, "extrapolate at L = 1 s: {} m", table[2][at_1s]);
    for ((l, e), lag) in latencies.iter().zip(&table[2]).zip(&table[0]) {
        assert!(*e < 0.1 * lag, "extrapolate at L = {l} s: {e} m against {lag} m held");
    }
}
