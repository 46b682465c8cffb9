//! Running one scenario to the end without a server: the loop the CLI uses.

use crate::sim::scenario::{Limits, Scenario, ScenarioError};
use crate::sim::world::{SimError, Summary, World};
use crate::trajectory::Trajectory;

/// The result of a whole run.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Every recorded frame (up to the failure, if any).
    pub trajectory: Trajectory,
    /// Summary at the end (or at the failure).
    pub summary: Summary,
    /// Why the run stopped early, if it did.
    pub failure: Option<SimError>,
}

/// Runs `scenario` to its end, calling `progress(step, n_steps)` every `progress_every` steps.
pub fn run_scenario(
    scenario: &Scenario,
    limits: &Limits,
    progress_every: u64,
    mut progress: impl FnMut(u64, u64),
) -> Result<RunOutcome, ScenarioError> {
    let mut world = World::new(scenario, limits)?;
    let mut trajectory = Trajectory::new();
    trajectory.push_frame(world.frame());
    let n = world.n_steps();
    let mut failure = None;
    while !world.is_done() {
        if let Err(e) = world.step() {
            failure = Some(e);
            break;
        }
        if world.is_record_step() {
            trajectory.push_frame(world.frame());
        }
        let k = world.frame().step;
        if progress_every > 0 && k % progress_every == 0 {
            progress(k, n);
        }
    }
    Ok(RunOutcome { trajectory, summary: world.summary(), failure })
}
