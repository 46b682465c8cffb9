//! Running a whole sweep without a server: variants on `workers` threads, rows handed back in
//! variant order. The CLI (`shoal sweep`) and the sweep benchmark use this; the service runs
//! variants on its own worker pool instead (`engine::sweeps`).

use crate::sim::scenario::Limits;
use crate::sim::sweep::{Sweep, VariantOutcome};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;

/// Runs every variant of `sweep` on `workers` threads and calls `on_row` with each row in
/// variant order (a row that finishes before an earlier one waits for it; rows are small).
/// Stops taking new variants once `stop` is raised; returns how many rows were handed over.
pub fn run_sweep(
    sweep: &Sweep,
    limits: &Limits,
    workers: usize,
    stop: &AtomicBool,
    mut on_row: impl FnMut(VariantOutcome),
) -> u64 {
    let total = sweep.total();
    let next = AtomicU64::new(0);
    let (tx, rx) = mpsc::channel::<VariantOutcome>();
    let mut handed = 0u64;
    std::thread::scope(|scope| {
        for _ in 0..workers.max(1) {
            let tx = tx.clone();
            let next = &next;
            scope.spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= total {
                        break;
                    }
                    if tx.send(sweep.run_variant(k, limits)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        // Reorder: rows arrive as they finish; hand them over by variant number.
        let mut waiting = BTreeMap::new();
        for row in rx {
            waiting.insert(row.variant, row);
            while let Some(row) = waiting.remove(&handed) {
                on_row(row);
                handed += 1;
            }
        }
    });
    handed
}
