//! Sweep throughput: variants per second of the paper's 4-vehicle scenario cut to 60 s, with 1
//! and 2 worker threads (issue 7's target: ≥ 1.8× from 1 to 2 workers on a 2-core machine, and
//! 10 000 variants in under 10 minutes).

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use shoal::sim::scenario::Limits;
use shoal::sim::sweep::{DEFAULT_MAX_VARIANTS, Sweep, parse_sweep};
use shoal::sweep_run::run_sweep;
use std::sync::atomic::AtomicBool;

/// Variants per measured iteration.
const VARIANTS: u64 = 16;

fn sweep() -> Sweep {
    let doc = format!(
        r#"{{"base": "paper-fig1",
            "vary": [{{"path": "duration_s", "values": [60]}},
                     {{"path": "vehicles[*].initial.position_m[0]",
                       "normal": {{"mean": 0, "std": 2}}, "offset": true}}],
            "samples": {VARIANTS}, "seed": 1}}"#
    );
    let doc = parse_sweep(&doc).expect("a valid sweep document");
    Sweep::new(doc, &Limits::default(), DEFAULT_MAX_VARIANTS).expect("a valid sweep")
}

fn variants_per_second(c: &mut Criterion) {
    let sweep = sweep();
    let limits = Limits::default();
    let mut group = c.benchmark_group("sweep_paper_60s");
    group.sample_size(10);
    group.throughput(Throughput::Elements(VARIANTS));
    for workers in [1usize, 2] {
        group.bench_with_input(BenchmarkId::new("workers", workers), &workers, |b, &w| {
            b.iter(|| {
                let stop = AtomicBool::new(false);
                let mut completed = 0;
                run_sweep(&sweep, &limits, w, &stop, |row| {
                    completed += u64::from(row.status.as_str() == "completed");
                });
                assert_eq!(completed, VARIANTS);
            });
        });
    }
    group.finish();
}

criterion_group!(benches, variants_per_second);
criterion_main!(benches);
