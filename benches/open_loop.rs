//! Open-loop vehicle-steps per second on one core: one `World::step` of the REMUS 100 model
//! (RK4, four evaluations of the 6-DOF dynamics per vehicle) for 1 and for 100 vehicles.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use shoal::sim::model::rk4_step;
use shoal::sim::scenario::{Limits, preset};
use shoal::sim::world::World;
use std::hint::black_box;

fn world(n_vehicles: usize) -> World {
    let mut s = preset("remus-turn").expect("preset exists");
    s.duration_s = 1e6;
    let v = s.vehicles[0].clone();
    s.vehicles = (0..n_vehicles)
        .map(|i| {
            let mut v = v.clone();
            v.initial.position_m[1] = 20.0 * i as f64;
            v
        })
        .collect();
    World::new(&s, &Limits { max_steps: u64::MAX, max_vehicles: 1000 }).expect("valid scenario")
}

fn open_loop(c: &mut Criterion) {
    let mut group = c.benchmark_group("open_loop_vehicle_steps");
    for n in [1usize, 100] {
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, &n| {
            let mut w = world(n);
            b.iter(|| {
                if w.step().is_err() {
                    w = world(n);
                }
                black_box(w.frame().t_s)
            });
        });
    }
    group.finish();
}

/// The integrator alone (no world bookkeeping), for comparison with the full step.
fn rk4_only(c: &mut Criterion) {
    let w = world(1);
    let model = w.plants()[0].model.clone();
    let act = w.frame().vehicles[0].command;
    let mut state = w.frame().vehicles[0].state;
    let mut group = c.benchmark_group("rk4_step");
    group.throughput(Throughput::Elements(1));
    group.bench_function("remus100", |b| {
        b.iter(|| {
            state = rk4_step(&model, black_box(&state), &act, 0.01);
            state.eta[0]
        })
    });
    let st = state;
    group.bench_function("state_dot", |b| b.iter(|| model.state_dot(black_box(&st), &act)));
    let angles = [0.1f64, -0.2, 2.5];
    group.bench_function("three_sin_cos", |b| {
        b.iter(|| {
            let a = black_box(angles);
            let (s0, c0) = a[0].sin_cos();
            let (s1, c1) = a[1].sin_cos();
            let (s2, c2) = a[2].sin_cos();
            s0 + c0 + s1 + c1 + s2 + c2
        })
    });
    group.finish();
}

criterion_group!(benches, open_loop, rk4_only);
criterion_main!(benches);
