use super::*;
use crate::sim::world::World;
use serde_json::json;

fn sweep(doc: Value) -> Result<Sweep, ScenarioError> {
    let doc: SweepDocument = serde_json::from_value(doc).expect("a sweep document");
    Sweep::new(doc, &Limits::default(), DEFAULT_MAX_VARIANTS)
}

fn short_paper() -> Value {
    let mut base = serde_json::to_value(preset("paper-fig1").unwrap()).unwrap();
    base["duration_s"] = json!(20.0);
    base
}

fn error_paths(e: ScenarioError) -> Vec<String> {
    e.errors.into_iter().map(|f| format!("{}: {}", f.path, f.message)).collect()
}

#[test]
fn a_grid_is_the_product_of_its_axes_first_axis_slowest() {
    let s = sweep(json!({
        "base": short_paper(),
        "vary": [
            {"path": "control.gains.k_R", "values": [0.5, 1.0, 1.7]},
            {"path": "vehicles[*].params.fin_limit_deg", "values": [15, 25]}
        ]
    }))
    .unwrap();
    assert_eq!(s.total(), 6);
    assert_eq!(s.grid_points(), 6);
    assert_eq!(s.columns(), ["control.gains.k_R", "vehicles[*].params.fin_limit_deg"]);
    let expected = [[0.5, 15.0], [0.5, 25.0], [1.0, 15.0], [1.0, 25.0], [1.7, 15.0], [1.7, 25.0]];
    for (k, want) in expected.iter().enumerate() {
        let v = s.variant(k as u64);
        assert_eq!(v.values, want);
        assert_eq!(v.document["control"]["gains"]["k_R"].as_f64(), Some(want[0]));
        for veh in v.document["vehicles"].as_array().unwrap() {
            assert_eq!(veh["params"]["fin_limit_deg"].as_f64(), Some(want[1]));
        }
        // Everything else is the base's.
        assert_eq!(v.document["structure"], s.base()["structure"]);
    }
    // With one sample per grid point, grid point k is variant k.
    assert_eq!(s.grid_values(3), [1.0, 25.0]);
    assert_eq!(s.grid_values(4), [1.7, 15.0]);
}

#[test]
fn random_axes_are_drawn_samples_times_per_grid_point() {
    let doc = json!({
        "base": short_paper(),
        "vary": [
            {"path": "control.gains.k_R", "values": [1.0, 2.0]},
            {"path": "vehicles[*].initial.position_m[0]", "normal": {"mean": 0, "std": 2}, "offset": true},
            {"path": "control.gains.k_u", "uniform": [400, 450]}
        ],
        "samples": 5,
        "seed": 42
    });
    let s = sweep(doc.clone()).unwrap();
    assert_eq!(s.total(), 10); // 2 grid points × 5 samples
    // One column for the grid axis, one per vehicle for the normal axis, one for the uniform.
    assert_eq!(s.columns().len(), 1 + 4 + 1);
    assert_eq!(s.columns()[1], "vehicles[0].initial.position_m[0]");
    assert_eq!(s.columns()[4], "vehicles[3].initial.position_m[0]");

    // Deterministic per seed.
    let again = sweep(doc.clone()).unwrap();
    for k in 0..10 {
        assert_eq!(s.variant(k), again.variant(k));
    }
    let mut other_doc = doc.clone();
    other_doc["seed"] = json!(43);
    let other = sweep(other_doc).unwrap();
    assert_ne!(s.variant(0).values, other.variant(0).values);

    // Offsets add to the base; each vehicle draws independently.
    let v = s.variant(3);
    let drawn = &v.values[1..5];
    assert!(drawn.windows(2).all(|w| w[0] != w[1]), "{drawn:?}");
    for (i, d) in drawn.iter().enumerate() {
        let base = s.base()["vehicles"][i]["initial"]["position_m"][0].as_f64().unwrap();
        let got = v.document["vehicles"][i]["initial"]["position_m"][0].as_f64().unwrap();
        assert_eq!(got, base + d);
    }
    let k_u = v.values[5];
    assert!((400.0..=450.0).contains(&k_u));

    // Common random numbers: sample 3 draws the same at both grid points (variants 3 and 8).
    assert_eq!(s.variant(3).values[1..], s.variant(8).values[1..]);
    assert_ne!(s.variant(3).values[0], s.variant(8).values[0]);
    let mut own = doc;
    own["common_random_numbers"] = json!(false);
    let own = sweep(own).unwrap();
    assert_ne!(own.variant(3).values[1..], own.variant(8).values[1..]);
}

/// The draws are the documented function of the ChaCha8 stream, computed here by hand.
#[test]
fn draws_follow_the_documented_generator() {
    let s = sweep(json!({
        "base": short_paper(),
        "vary": [
            {"path": "control.gains.k_u", "uniform": [400, 450]},
            {"path": "control.gains.k_R", "normal": {"mean": 1.7, "std": 0.1}}
        ],
        "samples": 3,
        "seed": 7
    }))
    .unwrap();
    for sample in 0..3u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        rng.set_stream(sample);
        let u = |rng: &mut ChaCha8Rng| (rng.next_u64() >> 11) as f64 / 2f64.powi(53);
        let k_u = 400.0 + 50.0 * u(&mut rng);
        let (u1, u2) = (1.0 - u(&mut rng), u(&mut rng));
        let k_r = 1.7 + 0.1 * ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos());
        assert_eq!(s.variant(sample).values, [k_u, k_r]);
    }
}

#[test]
fn normal_draws_have_the_stated_mean_and_spread() {
    let n = 20_000u64;
    let s = Sweep::new(
        serde_json::from_value(json!({
            "base": short_paper(),
            "vary": [{"path": "control.gains.k_R", "normal": {"mean": 1.0, "std": 0.5}}],
            "samples": n, "seed": 3
        }))
        .unwrap(),
        &Limits::default(),
        n,
    )
    .unwrap();
    let xs: Vec<f64> = (0..n).map(|k| s.variant(k).values[0]).collect();
    let mean = xs.iter().sum::<f64>() / n as f64;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    // Standard errors: σ/√n = 0.0035 for the mean, σ²·√(2/(n−1)) = 0.0025 for the variance;
    // 4 standard errors each.
    assert!((mean - 1.0).abs() < 4.0 * 0.5 / (n as f64).sqrt(), "mean {mean}");
    assert!((var - 0.25).abs() < 4.0 * 0.25 * (2.0 / (n - 1) as f64).sqrt(), "var {var}");
}

#[test]
fn bad_sweeps_name_the_offending_field() {
    let base = short_paper();
    let cases = [
        (
            json!({"base": base, "vary": [{"path": "control.gains.kR_typo", "values": [1]}]}),
            "variant 0: control.gains.kR_typo",
        ),
        (
            json!({"base": base, "vary": [{"path": "controls.gains.k_R", "values": [1]}]}),
            "vary[0].path: no field `controls` at (root)",
        ),
        (
            json!({"base": base, "vary": [{"path": "vehicles[9].initial.position_m[0]", "values": [1]}]}),
            "vary[0].path: index 9 is out of range at vehicles (4 elements)",
        ),
        (
            json!({"base": base, "vary": [{"path": "name", "values": [1]}]}),
            "vary[0].path: name is a string, not a number",
        ),
        (
            json!({"base": base, "vary": [{"path": "control.gains.k_R", "values": [1], "uniform": [0, 1]}]}),
            "vary[0]: give exactly one of",
        ),
        (
            json!({"base": base, "vary": [{"path": "control.gains.k_R", "values": []}]}),
            "vary[0].values: must hold at least one value",
        ),
        (
            json!({"base": base, "vary": [{"path": "control.gains.k_R", "uniform": [2, 1]}]}),
            "vary[0].uniform",
        ),
        (
            json!({"base": base, "vary": [{"path": "control.gains.k_R", "normal": {"mean": 0, "std": -1}}]}),
            "vary[0].normal.std",
        ),
        (
            json!({"base": base, "vary": [{"path": "realtime_factor", "normal": {"mean": 0, "std": 1}, "offset": true}]}),
            "vary[0].path: realtime_factor has no value in the base to offset",
        ),
        (json!({"base": base, "vary": [{"path": "a[", "values": [1]}]}), "vary[0].path"),
        (
            json!({"base": base, "vary": [
            {"path": "vehicles[*].initial.position_m[0]", "values": [1]},
            {"path": "vehicles[2].initial.position_m[0]", "values": [1]}]}),
            "vary[1].path: vehicles[2].initial.position_m[0] is already varied",
        ),
        (json!({"base": base, "samples": 0}), "samples: must be at least 1"),
        (json!({"base": base, "samples": 200_000}), "samples: the sweep has 200000 variants"),
        (json!({"base": "no-such-preset"}), "base: no preset named `no-such-preset`"),
        (json!({"base": 3}), "base: expected a scenario document or a preset name"),
    ];
    for (doc, want) in cases {
        let got = error_paths(sweep(doc).unwrap_err());
        assert!(got.iter().any(|g| g.starts_with(want)), "want {want:?}, got {got:?}");
    }
    let mut bad_base = base.clone();
    bad_base["dt_s"] = json!(-1);
    let got = error_paths(sweep(json!({"base": bad_base})).unwrap_err());
    assert!(got[0].starts_with("base.dt_s"), "{got:?}");
    // Unknown sweep fields and type errors carry their path.
    let e = parse_sweep(r#"{"base": "paper-fig1", "vary": [{"path": "x", "valus": [1]}]}"#);
    assert!(error_paths(e.unwrap_err())[0].starts_with("vary[0]"), "unknown field");
    let e = parse_sweep(r#"{"base": "paper-fig1", "samples": "ten"}"#);
    assert!(error_paths(e.unwrap_err())[0].starts_with("samples"));
    let e = parse_sweep(r#"{"vary": []}"#);
    assert!(error_paths(e.unwrap_err())[0].starts_with("base"));
}

#[test]
fn a_draw_out_of_range_makes_an_invalid_row_not_a_failed_sweep() {
    let s = sweep(json!({
        "base": short_paper(),
        "vary": [{"path": "dt_s", "values": [0.01, 5.0]}]
    }))
    .unwrap();
    let row = s.run_variant(1, &Limits::default());
    assert_eq!(row.status, VariantStatus::Invalid);
    assert!(row.reason.as_deref().unwrap().contains("dt_s"), "{row:?}");
    assert!(row.metrics.iter().all(Option::is_none));
}

/// A row is the run's own summary: the same numbers as running the variant's scenario directly.
#[test]
fn a_row_holds_the_variants_summary() {
    let s = sweep(json!({
        "base": short_paper(),
        "vary": [{"path": "control.gains.k_R", "values": [1.0, 1.7]}]
    }))
    .unwrap();
    let limits = Limits::default();
    let row = s.run_variant(1, &limits);
    assert_eq!(row.status, VariantStatus::Completed);
    let mut world = World::new(&s.scenario(1, &limits).unwrap(), &limits).unwrap();
    while !world.is_done() {
        world.step().unwrap();
    }
    let summary = world.summary();
    let names = s.metric_names();
    let get = |name: &str| row.metrics[names.iter().position(|n| n == name).unwrap()];
    assert_eq!(get("steps"), Some(2000.0));
    let v2 = summary.vehicles[2].formation.as_ref().unwrap();
    assert_eq!(get("v2_final_range_error_m"), Some(v2.final_range_error_m));
    assert_eq!(get("v2_peak_speed_mps"), Some(summary.vehicles[2].peak_speed_mps));
    let worst = summary
        .vehicles
        .iter()
        .map(|v| v.formation.as_ref().unwrap().final_range_error_m.abs())
        .fold(0.0, f64::max);
    assert_eq!(get("max_abs_final_range_error_m"), Some(worst));
    let clear = summary
        .vehicles
        .iter()
        .flat_map(|v| v.formation.as_ref().unwrap().min_clearance_m.clone())
        .fold(f64::INFINITY, f64::min);
    assert_eq!(get("min_clearance_m"), Some(clear));
    assert_eq!(get("lambda_per_s"), summary.lambda_per_s);

    // CSV: header and row line up, empty cells for absent metrics.
    let header = s.csv_header();
    let line = s.csv_row(&row);
    assert_eq!(header.split(',').count(), line.split(',').count());
    assert!(header.starts_with("variant,control.gains.k_R,status,steps,"));
    assert!(line.starts_with("1,1.7,completed,2000,"));
}

#[test]
fn aggregates_match_a_hand_count() {
    let names = vec!["a".to_string(), "b".to_string()];
    let row = |k, status, a: Option<f64>, b| VariantOutcome {
        variant: k,
        values: vec![],
        status,
        reason: None,
        metrics: vec![a, b],
    };
    let rows = [
        row(0, VariantStatus::Completed, Some(1.0), Some(10.0)),
        row(1, VariantStatus::Completed, Some(2.0), None),
        row(2, VariantStatus::Failed, Some(6.0), Some(30.0)),
        row(3, VariantStatus::Invalid, None, None),
    ];
    let agg = aggregate(&names, &rows);
    assert_eq!((agg.variants, agg.completed, agg.failed, agg.invalid), (4, 2, 1, 1));
    let a = &agg.metrics[0];
    assert_eq!(
        (a.n, a.mean, a.min, a.median, a.max),
        (3, Some(3.0), Some(1.0), Some(2.0), Some(6.0))
    );
    assert_eq!(a.std, Some((((1.0f64 - 3.0).powi(2) + 1.0 + 9.0) / 2.0).sqrt()));
    let b = &agg.metrics[1];
    assert_eq!((b.n, b.mean, b.median, b.std), (2, Some(20.0), Some(20.0), Some(200f64.sqrt())));
}

#[test]
fn a_string_axis_sets_names_and_refuses_what_its_field_does_not_take() {
    let s = sweep(json!({
        "base": short_paper(),
        "vary": [
            {"path": "control.leader_prediction", "values": ["none", "extrapolate"]},
            {"path": "control.gains.k_R", "values": [1.0, 2.0]}
        ]
    }))
    .unwrap();
    assert_eq!(s.total(), 4);
    let v = s.variant(2);
    assert_eq!(v.document["control"]["leader_prediction"], "extrapolate");
    assert_eq!(v.values, [1.0, 1.0], "the column holds the name's index");
    assert_eq!(s.grid_values(2), [1.0, 1.0]);
    let row = s.run_variant(2, &Limits::default());
    assert!(s.csv_row(&row).starts_with("2,extrapolate,1,completed,"), "{}", s.csv_row(&row));
    let refused = |axis: Value| {
        error_paths(sweep(json!({"base": short_paper(), "vary": [axis]})).unwrap_err())
    };
    let e = refused(json!({"path": "control.leader_prediction", "values": ["none", "psychic"]}));
    assert!(e[0].starts_with("vary[0].values[1]: `psychic`: control.leader_prediction"), "{e:?}");
    let e = refused(json!({"path": "control.gains.k_R", "values": ["high"]}));
    assert!(e[0].starts_with("vary[0].path: control.gains.k_R is a number, not a string"), "{e:?}");
    let e =
        refused(json!({"path": "control.leader_prediction", "values": ["none"], "offset": true}));
    assert!(e[0].starts_with("vary[0].offset"), "{e:?}");
}
