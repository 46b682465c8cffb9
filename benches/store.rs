//! Storage cost of a recorded run: the paper scenario (`paper-fig1`: 4 vehicles, 300 s, a frame
//! every 0.1 s = 3001 frames) encoded, written to SQLite, read back and decoded.
//!
//! Prints the blob's size in bytes per recorded vehicle-step (and per simulated vehicle-step),
//! then criterion measures encode, decode, and a whole write + read through `SqliteStore`.

use criterion::{Criterion, criterion_group, criterion_main};
use shoal::lifecycle::SessionStatus;
use shoal::sim::scenario::{Limits, preset};
use shoal::sim::world::{Frame, World};
use shoal::store::{NewSession, RunEnd, RunStore, SqliteStore, codec};
use std::hint::black_box;
use uuid::Uuid;

fn paper_frames() -> (Vec<Frame>, u64) {
    let s = preset("paper-fig1").expect("preset");
    let mut world = World::new(&s, &Limits::default()).expect("valid");
    let mut frames = vec![world.frame().clone()];
    while !world.is_done() {
        world.step().expect("paper-fig1 runs");
        if world.is_record_step() {
            frames.push(world.frame().clone());
        }
    }
    (frames, s.n_steps())
}

fn end(trajectory: Vec<u8>, n_frames: u64) -> RunEnd<'static> {
    RunEnd {
        status: SessionStatus::Completed,
        reason: None,
        step: 30_000,
        started_unix_s: Some(1.0),
        finished_unix_s: 2.0,
        wall_s: Some(1.0),
        summary_json: Some("{}".into()),
        events_json: "[]".into(),
        events_dropped: 0,
        n_frames,
        trajectory,
        commands_json: None,
    }
}

fn store_cost(c: &mut Criterion) {
    let (frames, n_steps) = paper_frames();
    let n_vehicles = frames[0].vehicles.len() as f64;
    let blob = codec::encode(&frames);
    let recorded = frames.len() as f64 * n_vehicles;
    println!(
        "paper-fig1: {} frames x {} vehicles -> {} bytes = {:.1} bytes per recorded vehicle-step \
         ({:.2} per simulated vehicle-step; raw f64 would be {} per recorded vehicle-step)",
        frames.len(),
        n_vehicles,
        blob.len(),
        blob.len() as f64 / recorded,
        blob.len() as f64 / (n_steps as f64 * n_vehicles),
        34 * 8 + 2
    );

    let dir = std::env::temp_dir().join(format!("shoal-bench-store-{}", std::process::id()));
    let store = SqliteStore::open_dir(&dir).expect("open the store");
    let mut seq = 0u64;

    let mut group = c.benchmark_group("store_paper_fig1");
    group.sample_size(20);
    group.bench_function("encode", |b| b.iter(|| codec::encode(black_box(&frames))));
    group.bench_function("decode", |b| {
        b.iter(|| codec::decode(black_box(&blob), 1 << 30).expect("decodes"))
    });
    group.bench_function("write_and_read_back", |b| {
        b.iter(|| {
            let id = Uuid::new_v4();
            let doc = "{}";
            let new = NewSession { id, seq, owner: None, created_unix_s: 0.0, document: doc };
            seq += 1;
            store.insert(&new).expect("insert");
            store.finish(&id, &end(codec::encode(&frames), frames.len() as u64)).expect("finish");
            let run = store.load_run(&id).expect("load").expect("stored");
            let back = codec::decode(&run.trajectory, 1 << 30).expect("decodes");
            store.delete(&id).expect("delete");
            back.len()
        })
    });
    group.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, store_cost);
criterion_main!(benches);
