//! Closed-loop vehicle-steps per second on one core: the formation controller (sonar, potential,
//! Step 1 and 2 laws, command filters) plus the 6-DOF plant, on the paper's 4-vehicle scenario;
//! and the whole 300 s paper run as one measurement.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use shoal::sim::scenario::{Limits, preset};
use shoal::sim::world::World;
use std::hint::black_box;

fn closed_loop(c: &mut Criterion) {
    let mut group = c.benchmark_group("closed_loop");
    for name in ["paper-fig1", "paper-no-obstacles"] {
        let s = preset(name).expect("preset exists");
        let n = s.vehicles.len() as u64;
        group.throughput(Throughput::Elements(n));
        group.bench_function(format!("{name}/vehicle_steps"), |b| {
            let mut w = World::new(&s, &Limits::default()).expect("valid");
            b.iter(|| {
                if w.is_done() {
                    w = World::new(&s, &Limits::default()).expect("valid");
                }
                w.step().expect("the paper presets do not diverge");
                black_box(w.frame().t_s)
            });
        });
    }
    group.finish();

    let mut whole = c.benchmark_group("paper_run");
    whole.sample_size(10);
    let s = preset("paper-fig1").expect("preset exists");
    whole.throughput(Throughput::Elements(s.n_steps() * s.vehicles.len() as u64));
    whole.bench_function("paper-fig1/300s", |b| {
        b.iter(|| {
            let mut w = World::new(&s, &Limits::default()).expect("valid");
            while !w.is_done() {
                w.step().expect("no divergence");
            }
            black_box(w.frame().t_s)
        })
    });
    whole.finish();
}

criterion_group!(benches, closed_loop);
criterion_main!(benches);
