//! Running a whole sweep without a server: variants on `workers` threads, rows handed back in
//! variant order. The CLI (`shoal sweep`) and the sweep benchmark use this; the service runs
//! variants on its own worker pool instead (`engine::sweeps`).

use crate::run::Commander;
use crate::sim::scenario::{Limits, Scenario};
use crate::sim::sweep::{Sweep, VariantOutcome, VariantRun};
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
    on_row: impl FnMut(VariantOutcome),
) -> u64 {
    run_sweep_with(sweep, limits, workers, stop, on_row, None)
}

/// Makes a variant's commander (an external controller process) from its scenario.
pub type CommanderFactory<'a> =
    &'a (dyn Fn(&Scenario) -> Result<Box<dyn Commander>, String> + Sync);

/// [`run_sweep`] with, under external control, one commander per running variant from
/// `commanders` (a variant whose commander cannot be made ends `failed` with why).
pub fn run_sweep_with(
    sweep: &Sweep,
    limits: &Limits,
    workers: usize,
    stop: &AtomicBool,
    mut on_row: impl FnMut(VariantOutcome),
    commanders: Option<CommanderFactory<'_>>,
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
                    let row = match commanders {
                        None => sweep.run_variant(k, limits),
                        Some(make) => run_commanded(sweep, k, limits, make),
                    };
                    if tx.send(row).is_err() {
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

/// Variant `k` with its own commander, which is told how the run ended.
fn run_commanded(
    sweep: &Sweep,
    k: u64,
    limits: &Limits,
    make: CommanderFactory<'_>,
) -> VariantOutcome {
    let mut run = match VariantRun::start(sweep, k, limits) {
        Ok(run) => run,
        Err(row) => return row,
    };
    let mut commander = match make(run.scenario()) {
        Ok(c) => c,
        Err(reason) => return run.failed(reason),
    };
    let row = loop {
        if let Some(row) = run.advance_with(u64::MAX, &mut |w| commander.answer(w)) {
            break row;
        }
    };
    commander.finish(row.status.as_str(), row.reason.as_deref());
    row
}
