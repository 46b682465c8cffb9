//! The command line (README, "Command line (contract)"): the subcommands and their flags, the
//! exit codes, and one module per command. Flags, environment variables, output bytes and exit
//! codes are a contract; `tests/deploy_files.rs` checks `serve --help` against the deployment
//! files.

mod controller;
mod documents;
mod healthcheck;
mod run;
mod serve;
mod sweep;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Exit code of a run that failed (diverged).
pub const EXIT_RUN_FAILED: u8 = 1;
/// Exit code of bad input: an unreadable or invalid document, an unknown preset, bad arguments.
pub const EXIT_BAD_INPUT: u8 = 2;

/// Formation-control simulation of underactuated torpedo AUVs.
#[derive(Parser)]
#[command(name = "shoal", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run one scenario to its end and print the summary as JSON on stdout.
    Run(run::RunArgs),
    /// Run every variant of a sweep document; print the summary (counts, statistics, speed) as
    /// JSON on stdout.
    Sweep(sweep::SweepArgs),
    /// Check a scenario document; print every problem with its JSON path.
    Validate {
        /// Scenario document (JSON).
        file: PathBuf,
    },
    /// List the built-in presets.
    Presets,
    /// Print a preset as a scenario document.
    Preset {
        /// Preset name.
        name: String,
    },
    /// Run the simulation service (REST + WebSocket) until SIGINT or SIGTERM.
    Serve(serve::ServeArgs),
    /// Probe a running server (a container's HEALTHCHECK): exits 0 if the URL answers 200.
    Healthcheck(healthcheck::HealthcheckArgs),
}

impl Command {
    /// Runs the command. `Err` is bad input (exit code [`EXIT_BAD_INPUT`]).
    pub fn run(self) -> Result<ExitCode> {
        match self {
            Self::Run(args) => run::run(args),
            Self::Sweep(args) => sweep::sweep(args),
            Self::Validate { file } => documents::validate(&file),
            Self::Presets => documents::presets(),
            Self::Preset { name } => documents::preset(&name),
            Self::Serve(args) => serve::serve(args),
            Self::Healthcheck(args) => healthcheck::healthcheck(args),
        }
    }
}

/// What `--out` writes, from its extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum OutFormat {
    Csv,
    Json,
}

impl OutFormat {
    /// The format of `--out FILE` (`None` without the flag); any extension but `.csv` and
    /// `.json` is bad input.
    fn of(out: Option<&Path>) -> Result<Option<Self>> {
        match out.map(|p| p.extension().and_then(|e| e.to_str()).unwrap_or("")) {
            None => Ok(None),
            Some("csv") => Ok(Some(Self::Csv)),
            Some("json") => Ok(Some(Self::Json)),
            Some(other) => bail!("--out must end in .csv or .json, not `.{other}`"),
        }
    }
}

/// The text of a document named on the command line.
fn read_document(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

/// Prints a line on stdout; a closed pipe (`shoal preset X | head`) ends the program quietly
/// instead of panicking, as command-line tools do.
fn print_stdout(text: &str) {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = writeln!(stdout, "{text}").and_then(|()| stdout.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("error: cannot write to stdout: {e}");
        std::process::exit(i32::from(EXIT_BAD_INPUT));
    }
}
