//! `shoal sweep`: every variant of a sweep document, no server; one row per variant in
//! `--out`, the statistics as JSON on stdout.

use super::controller::ChildController;
use super::{EXIT_BAD_INPUT, OutFormat, print_stdout, read_document};
use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use shoal::run::Commander;
use shoal::sim::scenario::Limits;
use shoal::sim::sweep::{Sweep, VariantOutcome, aggregate, parse_sweep};
use shoal::sweep_run::{CommanderFactory, run_sweep_with};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

// No doc comment: clap would show it in `shoal sweep --help` instead of the subcommand's.
#[derive(clap::Args)]
pub struct SweepArgs {
    /// Sweep document (JSON): `base`, `vary`, `samples`, `seed` (README, "Sweeps").
    file: PathBuf,
    /// Write one row per variant here: `.csv` (the service's results CSV) or `.json`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Worker threads (default: the number of cores).
    #[arg(long)]
    workers: Option<usize>,
    /// Most variants the sweep may have.
    #[arg(long, default_value_t = shoal::sim::sweep::DEFAULT_MAX_VARIANTS)]
    max_variants: u64,
    /// Most integration steps one variant may take.
    #[arg(long, default_value_t = Limits::default().max_steps)]
    max_steps: u64,
    /// An external controller for variants under `control.kind = "external"`: a shell command
    /// started once per running variant (JSON lines on its stdin/stdout, as `shoal run`).
    #[arg(long)]
    controller: Option<String>,
}

/// Runs the sweep of `args`; an invalid document prints each problem with its JSON path on
/// stderr (exit code 2).
pub fn sweep(args: SweepArgs) -> Result<ExitCode> {
    let file = &args.file;
    let text = read_document(file)?;
    let limits = Limits { max_steps: args.max_steps, ..Limits::default() };
    let sweep = match parse_sweep(&text).and_then(|doc| Sweep::new(doc, &limits, args.max_variants))
    {
        Ok(s) => s,
        Err(e) => {
            for fe in &e.errors {
                eprintln!("{}: {fe}", file.display());
            }
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    let workers = args.workers.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    });
    run_all(&sweep, &limits, workers, args.out.as_deref(), args.controller.as_deref())
}

/// Rows are written as they arrive (in variant order), so an interrupted sweep leaves the rows
/// it finished.
fn run_all(
    sweep: &Sweep,
    limits: &Limits,
    workers: usize,
    out: Option<&Path>,
    controller: Option<&str>,
) -> Result<ExitCode> {
    let make = |scenario: &shoal::sim::scenario::Scenario| -> Result<Box<dyn Commander>, String> {
        let cmd = controller.unwrap_or_default();
        ChildController::spawn(cmd, scenario, "")
            .map(|c| Box::new(c) as Box<dyn Commander>)
            .map_err(|e| e.to_string())
    };
    let commanders: Option<CommanderFactory<'_>> =
        controller.map(|_| &make as CommanderFactory<'_>);
    let format = OutFormat::of(out)?.unwrap_or(OutFormat::Csv);
    let mut writer = match out {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => None,
    };
    if let Some(w) = writer.as_mut() {
        let head = match format {
            OutFormat::Csv => sweep.csv_header(),
            OutFormat::Json => "[\n".to_string(),
        };
        w.write_all(head.as_bytes())?;
    }
    let bar = std::io::stderr().is_terminal().then(|| {
        let bar = ProgressBar::new(sweep.total());
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} variants, {per_sec}, {eta} left")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar
    });
    let started = Instant::now();
    let mut rows = Vec::with_capacity(sweep.total().min(1 << 20) as usize);
    let mut write_error = None;
    let stop = AtomicBool::new(false);
    run_sweep_with(
        sweep,
        limits,
        workers,
        &stop,
        |row| {
            if let Some(w) = writer.as_mut() {
                let line = match format {
                    OutFormat::Csv => sweep.csv_row(&row),
                    OutFormat::Json => {
                        let sep = if row.variant + 1 < sweep.total() { ",\n" } else { "\n" };
                        let named = serde_json::to_string(&shoal::wire::SweepRow::new(sweep, &row));
                        format!("{}{sep}", named.unwrap_or_default())
                    }
                };
                if let Err(e) = w.write_all(line.as_bytes()) {
                    write_error.get_or_insert(e);
                    stop.store(true, Ordering::Relaxed);
                }
            }
            if let Some(b) = &bar {
                b.inc(1);
            }
            // Only the metrics are kept for the statistics (not the values or reasons).
            rows.push(VariantOutcome { values: Vec::new(), reason: None, ..row });
        },
        commanders,
    );
    let wall_s = started.elapsed().as_secs_f64();
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(e) = write_error {
        bail!("cannot write {}: {e}", out.map_or("".into(), |p| p.display().to_string()));
    }
    if let Some(mut w) = writer {
        if format == OutFormat::Json {
            w.write_all(b"]\n")?;
        }
        w.flush().with_context(|| "cannot write the results")?;
    }
    let agg = aggregate(sweep.metric_names(), &rows);
    let doc = serde_json::json!({
        "sweep": sweep.name(),
        "variants": sweep.total(),
        "grid_points": sweep.grid_points(),
        "samples": sweep.samples(),
        "workers": workers,
        "wall_s": wall_s,
        "variants_per_s": rows.len() as f64 / wall_s.max(1e-9),
        "completed": agg.completed,
        "failed": agg.failed,
        "invalid": agg.invalid,
        "metrics": agg.metrics.iter().map(shoal::wire::MetricStats::from).collect::<Vec<_>>(),
    });
    print_stdout(&serde_json::to_string_pretty(&doc)?);
    Ok(ExitCode::SUCCESS)
}
