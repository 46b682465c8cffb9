//! Running one scenario to the end without a server: the loop the CLI uses.

use crate::sim::scenario::{Limits, Scenario, ScenarioError};
use crate::sim::world::{CommandRecord, SimError, Summary, World};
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
    /// Under external control, every command taken (what a replay feeds back).
    pub commands: Vec<CommandRecord>,
}

/// Gives a world under external control its commands: a controller process, a recorded log.
pub trait Commander {
    /// Supplies (or holds) the command due now, or says why the run must end.
    fn answer(&mut self, world: &mut World) -> Result<(), SimError>;

    /// The run is over: `status` (`completed`, `failed`) and why. Default: nothing to say.
    fn finish(&mut self, _status: &str, _reason: Option<&str>) {}
}

/// A [`Commander`] that replays a recorded command log: each record at its step, held where
/// it was held. The trajectory is the original's, bit for bit.
#[derive(Debug, Clone)]
pub struct Replay {
    records: std::vec::IntoIter<CommandRecord>,
}

impl Replay {
    /// Replays `records` in order.
    pub fn new(records: Vec<CommandRecord>) -> Self {
        Self { records: records.into_iter() }
    }
}

impl Commander for Replay {
    fn answer(&mut self, world: &mut World) -> Result<(), SimError> {
        let step = world.frame().step;
        let record = self.records.next().ok_or_else(|| {
            SimError::Controller(format!("the command log ends before step {step}"))
        })?;
        world
            .replay_command(&record)
            .map_err(|e| SimError::Controller(format!("command log, step {step}: {e}")))
    }
}

/// Refuses: the scenario wants a controller and none was given.
struct NoController;

impl Commander for NoController {
    fn answer(&mut self, _world: &mut World) -> Result<(), SimError> {
        Err(SimError::Controller(
            "the scenario is under external control and no controller was given".into(),
        ))
    }
}

/// Runs `scenario` to its end, calling `progress(step, n_steps)` every `progress_every` steps.
/// A scenario under external control fails at once: see [`run_scenario_with`].
pub fn run_scenario(
    scenario: &Scenario,
    limits: &Limits,
    progress_every: u64,
    progress: impl FnMut(u64, u64),
) -> Result<RunOutcome, ScenarioError> {
    run_scenario_with(scenario, limits, progress_every, progress, &mut NoController)
}

/// [`run_scenario`] with `commander` answering every command the world asks for. A frame is
/// recorded once its command is in place (it carries the command in force).
pub fn run_scenario_with(
    scenario: &Scenario,
    limits: &Limits,
    progress_every: u64,
    mut progress: impl FnMut(u64, u64),
    commander: &mut dyn Commander,
) -> Result<RunOutcome, ScenarioError> {
    let mut world = World::new(scenario, limits)?;
    let mut trajectory = Trajectory::new();
    let n = world.n_steps();
    let mut failure = None;
    let answer = |world: &mut World, commander: &mut dyn Commander| {
        if world.awaiting_command() { commander.answer(world) } else { Ok(()) }
    };
    match answer(&mut world, commander) {
        Ok(()) => trajectory.push_frame(world.frame()),
        Err(e) => failure = Some(e),
    }
    while failure.is_none() && !world.is_done() {
        if let Err(e) = world.step().map(|_| ()).and_then(|()| answer(&mut world, commander)) {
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
    let commands = world.command_log().to_vec();
    Ok(RunOutcome { trajectory, summary: world.summary(), failure, commands })
}
