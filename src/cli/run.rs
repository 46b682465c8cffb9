//! `shoal run`: one scenario to its end, no server; the summary as JSON on stdout, the
//! trajectory in `--out`.

use super::controller::ChildController;
use super::documents::named_preset;
use super::{EXIT_RUN_FAILED, OutFormat, print_stdout, read_document};
use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use shoal::run::{Commander, Replay, run_scenario, run_scenario_with};
use shoal::sim::scenario::{Limits, Scenario, parse_scenario};
use shoal::wire::control::{command_log_jsonl, parse_command_log};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

// No doc comment: clap would show it in `shoal run --help` instead of the subcommand's.
#[derive(clap::Args)]
pub struct RunArgs {
    /// Scenario document (JSON).
    #[arg(required_unless_present = "preset", conflicts_with = "preset")]
    file: Option<PathBuf>,
    /// Run a built-in preset instead of a file (see `shoal presets`).
    #[arg(long)]
    preset: Option<String>,
    /// Write the trajectory here: `.csv` or `.json`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Most integration steps a run may take.
    #[arg(long, default_value_t = Limits::default().max_steps)]
    max_steps: u64,
    /// An external controller (`control.kind = "external"`): a shell command, run once, that
    /// reads observations on stdin and writes commands on stdout (JSON lines).
    #[arg(long, conflicts_with = "replay")]
    controller: Option<String>,
    /// Feed the commands of a command log (JSON lines, as `--commands-out` writes them)
    /// instead of a controller: the recorded run again, bit for bit.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Write the commands taken (under external control) here, as JSON lines.
    #[arg(long)]
    commands_out: Option<PathBuf>,
}

/// Runs the scenario of `args`: exit code 0 if it completed, 1 if it failed (diverged).
pub fn run(args: RunArgs) -> Result<ExitCode> {
    let scenario = match (args.file, args.preset) {
        (Some(f), None) => load(&f)?,
        (None, Some(name)) => named_preset(&name)?,
        _ => bail!("give either a scenario file or --preset NAME"),
    };
    let limits = Limits { max_steps: args.max_steps, ..Limits::default() };
    let control = Control {
        controller: args.controller,
        replay: args.replay,
        commands_out: args.commands_out,
    };
    run_one(&scenario, args.out.as_deref(), &limits, control)
}

/// Where a run under external control gets its commands, and where they go.
struct Control {
    controller: Option<String>,
    replay: Option<PathBuf>,
    commands_out: Option<PathBuf>,
}

/// The commander for `control`: a child process, a replayed log, or none.
fn commander(scenario: &Scenario, control: &Control) -> Result<Option<Box<dyn Commander>>> {
    let level = match &scenario.control {
        shoal::sim::control::Control::External(e) => e.level,
        _ if control.controller.is_some() || control.replay.is_some() => {
            bail!("--controller and --replay need a scenario with control.kind = \"external\"")
        }
        _ => return Ok(None),
    };
    if let Some(cmd) = &control.controller {
        return Ok(Some(Box::new(ChildController::spawn(cmd, scenario, "")?)));
    }
    if let Some(path) = &control.replay {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let records = parse_command_log(&text, level, scenario.vehicles.len())
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        return Ok(Some(Box::new(Replay::new(records))));
    }
    bail!(
        "the scenario is under external control (control.kind = \"external\"): give \
         --controller CMD or --replay FILE"
    )
}

fn load(path: &Path) -> Result<Scenario> {
    let text = read_document(path)?;
    let scenario = parse_scenario(&text)
        .with_context(|| format!("{} is not a valid scenario", path.display()))?;
    Ok(scenario)
}

fn run_one(
    scenario: &Scenario,
    out: Option<&Path>,
    limits: &Limits,
    control: Control,
) -> Result<ExitCode> {
    let format = OutFormat::of(out)?;
    scenario.validate(limits).context("invalid scenario")?;
    let mut commander = commander(scenario, &control)?;
    let bar = std::io::stderr().is_terminal().then(|| {
        let bar = ProgressBar::new(scenario.n_steps());
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} steps, {eta} left")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar
    });
    let started = Instant::now();
    let progress = |k, _| {
        if let Some(b) = &bar {
            b.set_position(k);
        }
    };
    let outcome = match commander.as_deref_mut() {
        Some(c) => run_scenario_with(scenario, limits, 1000, progress, c),
        None => run_scenario(scenario, limits, 1000, progress),
    }
    .context("invalid scenario")?;
    let status = if outcome.failure.is_some() { "failed" } else { "completed" };
    let reason = outcome.failure.as_ref().map(|f| f.to_string());
    if let Some(c) = commander.as_deref_mut() {
        c.finish(status, reason.as_deref());
    }
    if let Some(path) = &control.commands_out {
        std::fs::write(path, command_log_jsonl(&outcome.commands))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let wall_s = started.elapsed().as_secs_f64();
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let (Some(path), Some(format)) = (out, format) {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let w = std::io::BufWriter::new(file);
        match format {
            OutFormat::Csv => outcome.trajectory.write_csv(w),
            OutFormat::Json => outcome.trajectory.write_json(w),
        }
        .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let mut doc = serde_json::to_value(shoal::wire::Summary::from(&outcome.summary))?;
    doc["status"] = status.into();
    doc["wall_s"] = wall_s.into();
    if let Some(f) = &outcome.failure {
        doc["reason"] = f.to_string().into();
    }
    print_stdout(&serde_json::to_string_pretty(&doc)?);
    match outcome.failure {
        Some(f) => {
            eprintln!("error: run failed: {f}");
            Ok(ExitCode::from(EXIT_RUN_FAILED))
        }
        None => Ok(ExitCode::SUCCESS),
    }
}
