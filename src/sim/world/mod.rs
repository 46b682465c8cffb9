//! A formation of vehicles stepped in time: `World::step` is the one entry point every runner
//! (CLI, service, sweep) uses, and everything they show comes out of it.

mod current_observer;
mod events;
mod external;
mod formation;
mod metrics;
mod obstacles;
pub mod operator;
mod prediction;
mod recovery;
mod structure;
mod summary;

pub use events::{Actuator, Event, EventKind};
pub use external::{CommandRecord, Detection, LeaderObservation, Observation, VehicleObservation};
pub use metrics::{CONVERGED_ANGLE_RAD, CONVERGED_RANGE_M, RateFit, fit_decay_rate};
pub use obstacles::{Closest, Cuboid, Cylinder, Obstacle, Sonar, Sphere};
pub use operator::{
    MAX_OPERATOR_COMMANDS, OPERATOR_TYPES, OperatorCommand, OperatorRecord, parse_operator,
};
pub use structure::{MotionSegment, Structure, VirtualStructure, spherical};
pub use summary::{FinalState, FormationSummary, LinkSummary, Summary, VehicleSummary};

use crate::sim::control::autopilot::Setpoint;
use crate::sim::control::external::{CommandError, External, VehicleCommand, setpoint_columns};
use crate::sim::control::{Control, Formation, OpenLoop, starts_by};
use crate::sim::disturbance::current::{ground_velocity, step_in_current};
use crate::sim::disturbance::dispersion::disperse;
use crate::sim::disturbance::link::AcousticLink;
use crate::sim::disturbance::{Current, Navigation};
use crate::sim::model::{Actuators, EulerTrig, Plant, VehicleModel, VehicleParams, VehicleState};
use crate::sim::scenario::{Limits, Scenario, ScenarioError};
use external::{Outside, Source};
use formation::FormationRun;
use metrics::FormationMetrics;
use nalgebra::{Vector3, Vector6};
use operator::OperatorLog;

/// What one vehicle looks like at one instant: the state at t and the command computed from it
/// (applied over [t, t + dt]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VehicleFrame {
    /// Plant state at t.
    pub state: VehicleState,
    /// Command after the thrust and fin limits.
    pub command: Actuators,
    /// Whether (thrust, stern, rudder) were limited.
    pub saturated: [bool; 3],
    /// Formation quantities (leader, errors, V₂, clearance); `None` under open-loop control.
    pub formation: Option<FormationFrame>,
}

/// What the formation controller sees and computes for one vehicle at one instant
/// (symbols of Li et al.; angles in radians, NED).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FormationFrame {
    /// Virtual leader position P_d [m].
    pub leader_m: [f64; 3],
    /// Leader speed u_ld [m/s].
    pub leader_u_mps: f64,
    /// Leader flight-path pitch θ_ld [rad].
    pub leader_theta_rad: f64,
    /// Leader course ψ_ld [rad], unwrapped.
    pub leader_psi_rad: f64,
    /// Vehicle speed u_l = ‖(u, v, w)‖ [m/s] (Eq. 3).
    pub u_l_mps: f64,
    /// Vehicle flight-path pitch θ_l = θ + θ_a [rad] (Eq. 3).
    pub theta_l_rad: f64,
    /// Vehicle course ψ_l = ψ + ψ_a [rad] (Eq. 3), unwrapped like ψ.
    pub psi_l_rad: f64,
    /// Speed command u^D after the clamp [m/s] (Eq. 9).
    pub u_d_mps: f64,
    /// Range to the leader r_e [m] (Eq. 5).
    pub r_e_m: f64,
    /// Range error r_e − c [m].
    pub range_error_m: f64,
    /// Speed error u_le = u^D − u_l [m/s].
    pub u_le_mps: f64,
    /// Pitch error θ_le = θ^D − θ_l [rad].
    pub theta_le_rad: f64,
    /// Course error ψ_le = ψ^D − ψ_l, wrapped to (−π, π] [rad].
    pub psi_le_rad: f64,
    /// Pitch-rate error e_q = α_q − q [rad/s].
    pub e_q_radps: f64,
    /// Yaw-rate error e_r = α_r cos θ − r [rad/s].
    pub e_r_radps: f64,
    /// This vehicle's share of V₂, Eq. (25) (including γ_γ Σ f_p).
    pub v2: f64,
    /// Smallest clearance to any obstacle [m] (negative inside); +∞ without obstacles.
    pub clearance_m: f64,
    /// Bit k set: obstacle k is in this vehicle's sonar memory Ω_i.
    pub detected_mask: u64,
    /// Whether the clamp u_min ≤ u^D ≤ u_max is active.
    pub u_d_clamped: bool,
    /// Whether the vehicle is declared trapped (Assumption 3: u^D = 0).
    pub trapped: bool,
}

impl FormationFrame {
    /// Number of real-valued quantities, [`Self::quantities`]' length.
    pub const N_QUANTITIES: usize = 19;

    /// The real-valued quantities in declaration order (`leader_m` … `clearance_m`), the order
    /// the binary stream frames and the stored trajectories use.
    pub fn quantities(&self) -> [f64; Self::N_QUANTITIES] {
        [
            self.leader_m[0],
            self.leader_m[1],
            self.leader_m[2],
            self.leader_u_mps,
            self.leader_theta_rad,
            self.leader_psi_rad,
            self.u_l_mps,
            self.theta_l_rad,
            self.psi_l_rad,
            self.u_d_mps,
            self.r_e_m,
            self.range_error_m,
            self.u_le_mps,
            self.theta_le_rad,
            self.psi_le_rad,
            self.e_q_radps,
            self.e_r_radps,
            self.v2,
            self.clearance_m,
        ]
    }

    /// The inverse of [`Self::quantities`], with the fields that are not real numbers.
    pub fn from_quantities(
        q: &[f64; Self::N_QUANTITIES],
        detected_mask: u64,
        u_d_clamped: bool,
        trapped: bool,
    ) -> Self {
        Self {
            leader_m: [q[0], q[1], q[2]],
            leader_u_mps: q[3],
            leader_theta_rad: q[4],
            leader_psi_rad: q[5],
            u_l_mps: q[6],
            theta_l_rad: q[7],
            psi_l_rad: q[8],
            u_d_mps: q[9],
            r_e_m: q[10],
            range_error_m: q[11],
            u_le_mps: q[12],
            theta_le_rad: q[13],
            psi_le_rad: q[14],
            e_q_radps: q[15],
            e_r_radps: q[16],
            v2: q[17],
            clearance_m: q[18],
            detected_mask,
            u_d_clamped,
            trapped,
        }
    }
}

/// Every vehicle at one instant.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    /// Step index k; t = k·dt.
    pub step: u64,
    /// Time t [s].
    pub t_s: f64,
    /// Per vehicle, in scenario order.
    pub vehicles: Vec<VehicleFrame>,
    /// When set-points are flown, per vehicle the one in force: (speed [m/s], depth [m],
    /// pitch [rad], heading [rad], yaw rate [rad/s]), NaN for the one of each pair not used;
    /// empty otherwise. Kept beside the vehicles, not in them, so that runs without set-points
    /// pay nothing per vehicle-frame.
    pub setpoints: Vec<[f64; 5]>,
}

/// Lets code take frames owned or shared (`&[Frame]` or `&[Arc<Frame>]`) alike.
impl AsRef<Frame> for Frame {
    fn as_ref(&self) -> &Frame {
        self
    }
}

/// Why a run stopped before its end.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A state left the finite numbers or the scenario's sanity bounds.
    #[error("vehicle {vehicle}: {quantity} at t={t_s:.3} s")]
    Diverged {
        /// Vehicle index.
        vehicle: usize,
        /// Time of detection [s].
        t_s: f64,
        /// What diverged, with its value and bound.
        quantity: String,
    },
    /// `step` was called after the last step.
    #[error("the run has already reached its duration")]
    Finished,
    /// `step` was called while the external controller's command for this step is due.
    #[error("waiting for the external controller's command for step {step}")]
    AwaitingCommand {
        /// The step the command is for.
        step: u64,
    },
    /// The external controller did not answer in time (`on_timeout: fail`), or went away.
    #[error("external controller: {0}")]
    Controller(String),
}

#[derive(Debug, Clone)]
enum Controller {
    OpenLoop(OpenLoop),
    Formation(Box<FormationRun>),
    /// An external controller or the autopilot's schedule.
    Outside(Box<Outside>),
}

#[derive(Debug, Clone, Copy)]
struct Bounds {
    max_speed_mps: f64,
    max_pitch_rad: f64,
    max_rate_radps: f64,
}

/// Accumulated per-vehicle statistics for the summary.
#[derive(Debug, Clone, Default)]
struct VehicleStats {
    saturated_s: [f64; 3],
    /// Largest ‖(u, v, w)‖² [m²/s²] (the root is taken once, for the summary).
    peak_speed_sq: f64,
}

/// A running simulation.
#[derive(Debug, Clone)]
pub struct World {
    name: String,
    dt_s: f64,
    n_steps: u64,
    record_every_steps: u64,
    plants: Vec<Plant>,
    controller: Controller,
    /// Formation statistics; `None` under open loop.
    metrics: Option<FormationMetrics>,
    bounds: Bounds,
    frame: Frame,
    events: Vec<Event>,
    stats: Vec<VehicleStats>,
    /// Each vehicle's attitude trig, carried from step to step (see `TRIG_REFRESH_STEPS`).
    trig: Vec<EulerTrig>,
    /// The open-loop command last applied (before the limits).
    open_loop_wanted: Option<Actuators>,
    /// When the open-loop schedule's next entry starts [s]: until then the command holds, and
    /// a step's update is this one comparison.
    open_loop_next_switch_s: f64,
    /// The ocean current and the vehicles' water-relative velocities; `None` (still water)
    /// keeps the plain step.
    water: Option<Box<Water>>,
    /// The operator's commands taken so far, and those still to apply (`world::operator`).
    operator: OperatorLog,
}

/// A world in a current (`disturbance::current`).
#[derive(Debug, Clone)]
struct Water {
    current: Current,
    /// Each vehicle's velocity relative to the water ν_r, the integrated state; the frame's ν
    /// (over ground) is formed from it after each step.
    nu_r: Vec<Vector6<f64>>,
}

/// Steps between exact recomputations of the carried attitude trig. Between them each step
/// updates it by angle-sum formulas (a few ulps per step), so it never strays more than
/// ~1e-14 from `sin_cos` of the angles; the refresh costs 3 `sin_cos` per 64 steps.
const TRIG_REFRESH_STEPS: u64 = 64;

impl World {
    /// Validates `scenario` against `limits` and builds the world at t = 0, with the first
    /// command already computed.
    pub fn new(scenario: &Scenario, limits: &Limits) -> Result<Self, ScenarioError> {
        scenario.validate(limits)?;
        let mut plants = Vec::with_capacity(scenario.vehicles.len());
        let mut vehicles = Vec::with_capacity(scenario.vehicles.len());
        for (i, v) in scenario.vehicles.iter().enumerate() {
            let params = VehicleParams::preset(&v.model)
                .ok_or_else(|| {
                    ScenarioError::single(format!("vehicles[{i}].model"), "unknown model")
                })?
                .with_overrides(&v.params)
                .map_err(|e| {
                    ScenarioError::single(format!("vehicles[{i}].params"), e.to_string())
                })?;
            let model = VehicleModel::new(params).map_err(|e| {
                ScenarioError::single(format!("vehicles[{i}].params"), e.to_string())
            })?;
            plants.push(Plant::new(model, scenario.plant));
            let init = &v.initial;
            let [x, y, z] = init.position_m;
            let [phi, theta, psi] = init.attitude_deg.map(f64::to_radians);
            let [u, vv, w] = init.velocity_mps;
            let [p, q, r] = init.rates_dps.map(f64::to_radians);
            let mut state = VehicleState {
                eta: Vector6::new(x, y, z, phi, theta, psi),
                nu: Vector6::new(u, vv, w, p, q, r),
            };
            if let Some(d) = &scenario.disturbances
                && let Some(spec) = &d.initial_dispersion
            {
                disperse(&mut state, spec, d.seed, i);
                let limit = scenario.divergence.max_pitch_deg.to_radians();
                // Not finite (cannot be, validated) or beyond the bound.
                if state.eta[4].abs().partial_cmp(&limit) != Some(std::cmp::Ordering::Less) {
                    return Err(ScenarioError::single(
                        "disturbances.initial_dispersion.attitude_std_deg",
                        format!(
                            "vehicle {i}: the drawn initial pitch {:.2} deg is beyond ±{} deg \
                             (divergence.max_pitch_deg); use a smaller std or another seed",
                            state.eta[4].to_degrees(),
                            scenario.divergence.max_pitch_deg
                        ),
                    ));
                }
            }
            vehicles.push(VehicleFrame { state, ..Default::default() });
        }
        let n = vehicles.len();
        let (controller, metrics) = match &scenario.control {
            Control::OpenLoop(ol) => (Controller::OpenLoop(ol.clone()), None),
            Control::Formation(f) => {
                let structure = scenario.structure.as_ref().ok_or_else(|| {
                    ScenarioError::single("structure", "formation control needs a structure")
                })?;
                let run = FormationRun::new(
                    (**f).clone(),
                    VirtualStructure::new(structure),
                    scenario.obstacles.clone(),
                    scenario.sonar.unwrap_or_default(),
                    scenario.dt_s,
                    n,
                    scenario
                        .disturbances
                        .as_ref()
                        .and_then(|d| AcousticLink::new(d, scenario.dt_s, n)),
                );
                let metrics = FormationMetrics::new(n, run.n_obstacles(), run.lambda(), structure);
                (Controller::Formation(Box::new(run)), Some(metrics))
            }
            Control::External(e) => {
                let source = Source::External {
                    spec: (**e).clone(),
                    period_steps: e.period_steps(scenario.dt_s),
                    awaiting: false,
                };
                outside(scenario, source, n)
            }
            Control::Autopilot(a) => outside(scenario, Source::Schedule((**a).clone()), n),
        };
        let d = &scenario.divergence;
        let mut world = Self {
            name: scenario.name.clone(),
            dt_s: scenario.dt_s,
            n_steps: scenario.n_steps(),
            record_every_steps: scenario.record_every_steps(),
            plants,
            controller,
            metrics,
            bounds: Bounds {
                max_speed_mps: d.max_speed_mps,
                max_pitch_rad: d.max_pitch_deg.to_radians(),
                max_rate_radps: d.max_rate_dps.to_radians(),
            },
            frame: Frame { step: 0, t_s: 0.0, vehicles, setpoints: Vec::new() },
            events: Vec::new(),
            stats: vec![VehicleStats::default(); n],
            trig: Vec::new(),
            open_loop_wanted: None,
            open_loop_next_switch_s: f64::NEG_INFINITY,
            water: None,
            operator: OperatorLog::default(),
        };
        world.refresh_trig();
        if let Some(d) = &scenario.disturbances
            && let Some(spec) = &d.current
        {
            // The document's initial velocity is through the water.
            let current = Current::new(spec, scenario.dt_s, d.seed);
            let v_c = current.velocity_mps();
            let nu_r = world.frame.vehicles.iter().map(|vf| vf.state.nu).collect();
            for (vf, trig) in world.frame.vehicles.iter_mut().zip(&world.trig) {
                vf.state.nu = ground_velocity(&vf.state.nu, trig, &v_c);
            }
            world.water = Some(Box::new(Water { current, nu_r }));
        }
        world.update_commands();
        world.update_peaks();
        Ok(world)
    }

    /// The current frame (state at t and the command computed at t).
    pub fn frame(&self) -> &Frame {
        &self.frame
    }

    /// Events raised by the last call to `step` (or by construction).
    pub fn events(&self) -> &[Event] {
        &self.events
    }

    /// Integration step [s].
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Total steps of the run.
    pub fn n_steps(&self) -> u64 {
        self.n_steps
    }

    /// Steps between recorded frames.
    pub fn record_every_steps(&self) -> u64 {
        self.record_every_steps
    }

    /// Whether the current frame is one to record (every `record_every_steps`, and the last).
    pub fn is_record_step(&self) -> bool {
        self.frame.step.is_multiple_of(self.record_every_steps) || self.is_done()
    }

    /// Whether the run has reached its duration.
    pub fn is_done(&self) -> bool {
        self.frame.step >= self.n_steps
    }

    /// Number of vehicles.
    pub fn n_vehicles(&self) -> usize {
        self.plants.len()
    }

    /// The plants (vehicle models), in scenario order.
    pub fn plants(&self) -> &[Plant] {
        &self.plants
    }

    /// Advances every vehicle by one `dt` with the held commands, then computes the next ones.
    /// Under external control, at a control step the next command is then due: the frame's
    /// command is the one in force until [`Self::supply_command`] (or [`Self::hold_command`])
    /// takes the new one, and `step` refuses to go on before.
    pub fn step(&mut self) -> Result<&Frame, SimError> {
        if self.is_done() {
            return Err(SimError::Finished);
        }
        if self.awaiting_command() {
            return Err(SimError::AwaitingCommand { step: self.frame.step });
        }
        self.events.clear();
        let dt = self.dt_s;
        if self.water.is_some() {
            self.step_in_water();
        } else {
            self.step_still_water();
        }
        // k·dt, not a running sum, so that times do not drift.
        self.frame.t_s = self.frame.step as f64 * dt;
        self.check_divergence_and_peaks()?;
        if self.operator.next_step == self.frame.step {
            self.apply_operator();
        }
        self.update_commands();
        Ok(&self.frame)
    }

    /// Takes an operator's command, to apply at the next step or at the first step at or
    /// after `at_s` [s]; returns its record (its step, and an added obstacle's index).
    /// Formation control only. Errors name the command's fields.
    pub fn schedule_operator(
        &mut self,
        command: OperatorCommand,
        at_s: Option<f64>,
    ) -> Result<OperatorRecord, ScenarioError> {
        let now = self.frame.step;
        let step = match at_s {
            None => now + 1,
            Some(t) if !t.is_finite() => {
                return Err(ScenarioError::single("at_s", "expected a finite number"));
            }
            Some(t) => {
                let k = (t / self.dt_s - 1e-9).ceil().max(0.0) as u64;
                if k <= now {
                    return Err(ScenarioError::single(
                        "at_s",
                        format!(
                            "{t} s is not after the run's present (t = {:.3} s, step {now}); \
                             leave at_s out for the next step",
                            self.frame.t_s
                        ),
                    ));
                }
                k
            }
        };
        self.schedule_at(command, step)
    }

    /// Takes back a recorded command (a rerun's replay) at its step; it must come in its
    /// order (`seq`) and be for a step still ahead.
    pub fn replay_operator(&mut self, record: &OperatorRecord) -> Result<(), ScenarioError> {
        if record.seq != self.operator.len() as u64 {
            return Err(ScenarioError::single(
                "seq",
                format!("recorded as command {}, expected {}", record.seq, self.operator.len()),
            ));
        }
        if record.step <= self.frame.step {
            return Err(ScenarioError::single(
                "step",
                format!("step {} is not after the run's step {}", record.step, self.frame.step),
            ));
        }
        let taken = self.schedule_at(record.command.clone(), record.step)?;
        if taken.obstacle != record.obstacle {
            self.operator.pop_unapplied();
            return Err(ScenarioError::single("obstacle", "recorded with another index"));
        }
        Ok(())
    }

    fn schedule_at(
        &mut self,
        command: OperatorCommand,
        step: u64,
    ) -> Result<OperatorRecord, ScenarioError> {
        let n = self.n_vehicles();
        let formation = matches!(self.controller, Controller::Formation(_));
        let Some(run) = formation_run(&mut self.controller) else {
            return Err(ScenarioError::single(
                "type",
                "operator commands need a virtual structure: formation control, or external \
                 or autopilot control with a `structure`",
            ));
        };
        if !formation && matches!(command, OperatorCommand::Recall(_)) {
            return Err(ScenarioError::single(
                "type",
                "recall needs formation control: under external or autopilot control the \
                 controller commands the vehicles",
            ));
        }
        if self.frame.step >= self.n_steps {
            return Err(ScenarioError::single("(root)", "the run has reached its end"));
        }
        if step > self.n_steps {
            return Err(ScenarioError::single(
                "at_s",
                format!("after the run's end ({} s)", self.n_steps as f64 * self.dt_s),
            ));
        }
        if self.operator.len() >= MAX_OPERATOR_COMMANDS {
            return Err(ScenarioError::single(
                "(root)",
                format!("a run takes at most {MAX_OPERATOR_COMMANDS} operator commands"),
            ));
        }
        operator::check(&command, n, run.n_obstacles())?;
        if matches!(command, OperatorCommand::AppendMotion(_))
            && run.structure_mut().n_segments() >= crate::sim::scenario::MAX_MOTION_SEGMENTS
        {
            return Err(ScenarioError::single(
                "(root)",
                format!(
                    "the plan holds {} motion segments already",
                    crate::sim::scenario::MAX_MOTION_SEGMENTS
                ),
            ));
        }
        let obstacle = match &command {
            OperatorCommand::AddObstacle(add) => {
                let k = run.reserve_obstacle(add.obstacle.clone());
                if let Some(m) = self.metrics.as_mut() {
                    m.add_obstacle();
                }
                Some(k)
            }
            _ => None,
        };
        let record = OperatorRecord { seq: self.operator.len() as u64, step, obstacle, command };
        self.operator.push(record.clone());
        Ok(record)
    }

    /// Takes back the latest operator command if it has not applied yet (its record could
    /// not be kept); returns whether it did.
    pub fn unschedule_last_operator(&mut self) -> bool {
        let Some(record) = self.operator.pop_unapplied() else { return false };
        if record.obstacle.is_some()
            && let Some(run) = formation_run(&mut self.controller)
        {
            run.unreserve_obstacle();
            if let Some(m) = self.metrics.as_mut() {
                m.remove_last_obstacle();
            }
        }
        true
    }

    /// Every operator command taken so far, in order of arrival.
    pub fn operator_log(&self) -> &[OperatorRecord] {
        self.operator.records()
    }

    /// Applies the operator's commands due at this step (before this step's commands are
    /// computed), each raising an `operator` event.
    #[inline(never)]
    fn apply_operator(&mut self) {
        let (step, t_s) = (self.frame.step, self.frame.t_s);
        while let Some(record) = self.operator.take_due(step) {
            let Some(run) = formation_run(&mut self.controller) else { break };
            match &record.command {
                OperatorCommand::Recall(r) => {
                    let eta = &self.frame.vehicles[r.vehicle].state.eta;
                    let p = Vector3::new(eta[0], eta[1], eta[2]);
                    run.recall(r.vehicle, &p, eta[5], t_s);
                }
                OperatorCommand::SetNode(n) => {
                    run.structure_mut().set_offset(n.vehicle, Vector3::from(n.offset_m));
                }
                OperatorCommand::AppendMotion(_) => {
                    if let Some(segment) = record.command.segment(t_s) {
                        run.structure_mut().replace_from(t_s, &segment);
                        if let Some(m) = self.metrics.as_mut() {
                            m.replace_plan_from(t_s);
                        }
                    }
                }
                OperatorCommand::AddObstacle(_) => {
                    if let Some(k) = record.obstacle {
                        run.show_obstacle(k);
                    }
                }
                OperatorCommand::RemoveObstacle(r) => run.remove_obstacle(r.obstacle),
            }
            self.events.push(Event {
                step,
                t_s,
                vehicle: record.command.vehicle(),
                kind: EventKind::Operator {
                    seq: record.seq,
                    obstacle: record.obstacle,
                    command: record.command,
                },
            });
        }
    }

    /// [`Self::step`]'s integration in still water: every vehicle's (η, ν) by one RK4 step.
    #[inline(always)]
    fn step_still_water(&mut self) {
        let dt = self.dt_s;
        for (((vf, plant), stats), trig) in self
            .frame
            .vehicles
            .iter_mut()
            .zip(&self.plants)
            .zip(&mut self.stats)
            .zip(&mut self.trig)
        {
            if vf.saturated != [false; 3] {
                accumulate_saturation(stats, vf.saturated, dt);
            }
            (vf.state, *trig) = plant.step_carrying(&vf.state, trig, &vf.command, dt);
        }
        self.frame.step += 1;
        if self.frame.step.is_multiple_of(TRIG_REFRESH_STEPS) {
            self.refresh_trig();
        }
    }

    /// [`Self::step`]'s integration in a current: every vehicle's (η, ν_r) through the water
    /// held at its value at t (`disturbance::current`), then the water moves on, then ν over
    /// ground from ν_r and the current at t + dt.
    #[inline(never)]
    fn step_in_water(&mut self) {
        let Some(mut water) = self.water.take() else { return };
        self.step_in_water_with(&mut water);
        self.water = Some(water);
    }

    #[inline(always)]
    fn step_in_water_with(&mut self, water: &mut Water) {
        let dt = self.dt_s;
        let v_c = water.current.velocity_mps();
        for ((((vf, plant), stats), trig), nu_r) in self
            .frame
            .vehicles
            .iter_mut()
            .zip(&self.plants)
            .zip(&mut self.stats)
            .zip(&mut self.trig)
            .zip(&mut water.nu_r)
        {
            if vf.saturated != [false; 3] {
                accumulate_saturation(stats, vf.saturated, dt);
            }
            let (next, next_trig) =
                step_in_current(plant, &vf.state.eta, nu_r, trig, &vf.command, dt, &v_c);
            (vf.state.eta, *nu_r, *trig) = (next.eta, next.nu, next_trig);
        }
        water.current.advance(dt);
        self.frame.step += 1;
        if self.frame.step.is_multiple_of(TRIG_REFRESH_STEPS) {
            self.refresh_trig();
        }
        let v_c = water.current.velocity_mps();
        for ((vf, trig), nu_r) in self.frame.vehicles.iter_mut().zip(&self.trig).zip(&water.nu_r) {
            vf.state.nu = ground_velocity(nu_r, trig, &v_c);
        }
    }

    /// The current now, v_c [m/s], NED; `None` in still water.
    pub fn current_mps(&self) -> Option<[f64; 3]> {
        self.water.as_ref().map(|w| w.current.velocity_mps().into())
    }

    /// Vehicle `vehicle`'s current estimate v̂_c [m/s], NED, under formation control with
    /// `velocity_source: "estimated"` (`world::current_observer`); `None` otherwise.
    pub fn estimated_current_mps(&self, vehicle: usize) -> Option<[f64; 3]> {
        match &self.controller {
            Controller::Formation(run) => run.estimated_current_mps(vehicle).map(Into::into),
            _ => None,
        }
    }

    /// How vehicle `vehicle`'s controller last saw itself and its leader, when the
    /// disturbances make that differ from the truth (position fixes, acoustic link); `None`
    /// otherwise (and under open-loop control).
    pub fn navigation(&self, vehicle: usize) -> Option<Navigation> {
        match &self.controller {
            Controller::Formation(run) => run.navigation(vehicle),
            Controller::Outside(out) => out.observer.as_ref().and_then(|r| r.navigation(vehicle)),
            Controller::OpenLoop(_) => None,
        }
    }

    /// Whether an external controller's command is due for the current step.
    pub fn awaiting_command(&self) -> bool {
        matches!(&self.controller, Controller::Outside(out) if out.awaiting())
    }

    /// The external control spec, under external control.
    pub fn external(&self) -> Option<&External> {
        match &self.controller {
            Controller::Outside(out) => out.external(),
            _ => None,
        }
    }

    /// Steps per control period under external control (1 otherwise).
    pub fn control_period_steps(&self) -> u64 {
        match &self.controller {
            Controller::Outside(out) => out.period_steps(),
            _ => 1,
        }
    }

    /// What the controller sees now (every vehicle's navigation, leader and detections).
    pub fn observation(&self) -> Observation {
        let (t_s, step) = (self.frame.t_s, self.frame.step);
        let vehicles = match &self.controller {
            Controller::Outside(out) => self
                .frame
                .vehicles
                .iter()
                .enumerate()
                .map(|(i, vf)| {
                    let mut v = out.observe(
                        i,
                        &vf.state,
                        t_s,
                        vf.formation.as_ref().map(|f| f.detected_mask),
                    );
                    v.velocity_water_mps =
                        self.water.as_ref().map(|w| [w.nu_r[i][0], w.nu_r[i][1], w.nu_r[i][2]]);
                    v
                })
                .collect(),
            _ => Vec::new(),
        };
        Observation { step, t_s, vehicles }
    }

    /// Takes the external controller's command for the current step (`log`: its `log`
    /// object as compact JSON, recorded as an event). Refused, with nothing changed, when no
    /// command is due or it does not fit: the wrong number of vehicles, the wrong level, a
    /// number that is not finite, a set-point out of range. Events: see [`Self::events`].
    pub fn supply_command(
        &mut self,
        vehicles: &[VehicleCommand],
        log: Option<String>,
    ) -> Result<(), CommandError> {
        let (step, t_s) = (self.frame.step, self.frame.t_s);
        let Controller::Outside(out) = &mut self.controller else {
            return Err(CommandError::new("(root)", "this run is not under external control"));
        };
        out.take(step, vehicles, log.clone())?;
        self.events.clear();
        if let Some(log) = log {
            self.events.push(Event {
                step,
                t_s,
                vehicle: 0,
                kind: EventKind::ControllerLog { log },
            });
        }
        self.apply_outside();
        Ok(())
    }

    /// No command came in time: under `on_timeout: hold` keeps the command in force, records a
    /// `command_held` event per vehicle and returns true; otherwise returns false (the run
    /// is to end `failed`).
    pub fn hold_command(&mut self) -> bool {
        let (step, t_s) = (self.frame.step, self.frame.t_s);
        let Controller::Outside(out) = &mut self.controller else { return false };
        if !out.hold(step) {
            return false;
        }
        self.events.clear();
        for vehicle in 0..self.frame.vehicles.len() {
            self.events.push(Event { step, t_s, vehicle, kind: EventKind::CommandHeld });
        }
        self.apply_outside();
        true
    }

    /// Feeds back one recorded command (a replay): supplied or held as it was.
    pub fn replay_command(&mut self, record: &CommandRecord) -> Result<(), CommandError> {
        if record.step != self.frame.step {
            return Err(CommandError::new(
                "step",
                format!(
                    "recorded for step {}, the run is at step {}",
                    record.step, self.frame.step
                ),
            ));
        }
        if record.held {
            if self.hold_command() {
                return Ok(());
            }
            return Err(CommandError::new("held", "the scenario does not hold on timeout"));
        }
        self.supply_command(&record.vehicles, record.log.clone())
    }

    /// Every command taken so far under external control, one per control period.
    pub fn command_log(&self) -> &[CommandRecord] {
        match &self.controller {
            Controller::Outside(out) => out.log(),
            _ => &[],
        }
    }

    /// Vehicle `i`'s autopilot set-point in force, when set-points are flown.
    pub fn setpoint(&self, i: usize) -> Option<Setpoint> {
        match &self.controller {
            Controller::Outside(out) => out.setpoint(i, self.frame.t_s),
            _ => None,
        }
    }

    /// Whether this run's vehicles fly autopilot set-points (the CSV gets set-point columns).
    pub fn flies_setpoints(&self) -> bool {
        match &self.controller {
            Controller::Outside(out) => out.flies_setpoints(),
            _ => false,
        }
    }

    /// Every vehicle's command for the step from now, from the outside commands in force.
    fn apply_outside(&mut self) {
        let (step, t_s) = (self.frame.step, self.frame.t_s);
        let Controller::Outside(out) = &mut self.controller else { return };
        for (vehicle, (vf, plant)) in self.frame.vehicles.iter_mut().zip(&self.plants).enumerate() {
            let wanted = out.wanted(vehicle, plant, &vf.state, t_s);
            apply_command(vf, &plant.model, wanted, &mut self.events, step, t_s, vehicle);
        }
        if out.flies_setpoints() {
            self.frame.setpoints.clear();
            let n = self.frame.vehicles.len();
            self.frame.setpoints.extend(
                (0..n).map(|i| {
                    out.setpoint(i, t_s).map_or([f64::NAN; 5], |sp| setpoint_columns(&sp))
                }),
            );
        }
    }

    /// The summary of the run so far.
    pub fn summary(&self) -> Summary {
        let mut summary = Summary::new(
            &self.name,
            &self.frame,
            self.stats.iter().map(|s| (s.saturated_s, s.peak_speed_sq.sqrt())),
            self.metrics.as_ref(),
            self.dt_s,
        );
        let run = match &self.controller {
            Controller::Formation(run) => Some(run.as_ref()),
            Controller::Outside(out) => out.observer.as_deref(),
            Controller::OpenLoop(_) => None,
        };
        summary.link = run
            .and_then(|r| r.packet_counts())
            .map(|(packets_sent, packets_lost)| LinkSummary { packets_sent, packets_lost });
        if let Controller::Formation(run) = &self.controller {
            for (i, v) in summary.vehicles.iter_mut().enumerate() {
                if let Some(f) = v.formation.as_mut() {
                    (f.trapped_s, f.surfaced_s, f.rejoined_s) = run.trap_times(i);
                    f.recalled_s = run.recalled_s(i);
                }
            }
        }
        summary
    }

    /// Recomputes every vehicle's attitude trig from its angles.
    fn refresh_trig(&mut self) {
        self.trig.clear();
        self.trig.extend(self.frame.vehicles.iter().map(|vf| EulerTrig::of(&vf.state.eta)));
    }

    /// Screens every vehicle for divergence and updates its peak speed (one pass).
    fn check_divergence_and_peaks(&mut self) -> Result<(), SimError> {
        let b = self.bounds;
        let (max_speed_sq, max_rate) = (b.max_speed_mps * b.max_speed_mps, b.max_rate_radps);
        for (vehicle, (vf, stats)) in self.frame.vehicles.iter().zip(&mut self.stats).enumerate() {
            let s = &vf.state;
            // Cheap screen first: a NaN or infinity anywhere makes the sum × 0 a NaN.
            let sum = s.eta.sum() + s.nu.sum();
            let speed_sq = s.nu[0] * s.nu[0] + s.nu[1] * s.nu[1] + s.nu[2] * s.nu[2];
            let rate = s.nu[3].abs().max(s.nu[4].abs()).max(s.nu[5].abs());
            if (sum * 0.0).is_nan()
                || speed_sq > max_speed_sq
                || s.eta[4].abs() > b.max_pitch_rad
                || rate > max_rate
            {
                return Err(self.divergence_reason(vehicle));
            }
            stats.peak_speed_sq = stats.peak_speed_sq.max(speed_sq);
        }
        Ok(())
    }

    /// Names what diverged for `vehicle` (called once, on failure).
    fn divergence_reason(&self, vehicle: usize) -> SimError {
        let s = &self.frame.vehicles[vehicle].state;
        let b = self.bounds;
        let quantity = if let Some(k) = s.eta.iter().chain(s.nu.iter()).position(|x| !x.is_finite())
        {
            format!("state {} not finite", STATE_NAMES[k])
        } else if s.nu.fixed_rows::<3>(0).norm() > b.max_speed_mps {
            format!(
                "speed {:.3} m/s beyond {} m/s",
                s.nu.fixed_rows::<3>(0).norm(),
                b.max_speed_mps
            )
        } else if s.eta[4].abs() > b.max_pitch_rad {
            format!(
                "pitch {:.2} deg beyond ±{:.2} deg",
                s.eta[4].to_degrees(),
                b.max_pitch_rad.to_degrees()
            )
        } else {
            format!(
                "angular rate {:.1} deg/s beyond {:.1} deg/s",
                s.nu.fixed_rows::<3>(3).amax().to_degrees(),
                b.max_rate_radps.to_degrees()
            )
        };
        SimError::Diverged { vehicle, t_s: self.frame.t_s, quantity }
    }

    fn update_commands(&mut self) {
        let t_s = self.frame.t_s;
        let step = self.frame.step;
        // Only the formation metrics use it: open loop skips the modulo.
        let record = self.metrics.is_some() && self.is_record_step();
        match &mut self.controller {
            Controller::OpenLoop(ol) => {
                if !starts_by(self.open_loop_next_switch_s, t_s) {
                    return;
                }
                let wanted;
                (wanted, self.open_loop_next_switch_s) = ol.segment_at(t_s);
                // The limits are a pure function of the wanted command, the same for every
                // step of a schedule segment: nothing changes until the schedule does.
                if self.open_loop_wanted == Some(wanted) {
                    return;
                }
                self.open_loop_wanted = Some(wanted);
                for (vehicle, (vf, plant)) in
                    self.frame.vehicles.iter_mut().zip(&self.plants).enumerate()
                {
                    apply_command(vf, &plant.model, wanted, &mut self.events, step, t_s, vehicle);
                }
            }
            Controller::Formation(run) => {
                let metrics = self.metrics.as_mut().expect("formation runs keep metrics");
                let water_m =
                    self.water.as_ref().map_or(Vector3::zeros(), |w| w.current.displacement_m());
                for (vehicle, ((vf, plant), trig)) in
                    self.frame.vehicles.iter_mut().zip(&self.plants).zip(&self.trig).enumerate()
                {
                    let nu_r = self.water.as_ref().map(|w| &w.nu_r[vehicle]);
                    let update = run.update(
                        vehicle,
                        plant,
                        &vf.state,
                        trig,
                        step,
                        t_s,
                        &water_m,
                        nu_r,
                        &vf.command,
                        &mut self.events,
                    );
                    apply_command(
                        vf,
                        &plant.model,
                        update.wanted,
                        &mut self.events,
                        step,
                        t_s,
                        vehicle,
                    );
                    metrics.observe(
                        vehicle,
                        t_s,
                        self.dt_s,
                        &update.frame,
                        run.clearances(),
                        vf.saturated,
                        record,
                    );
                    vf.formation = Some(update.frame);
                }
            }
            Controller::Outside(out) => {
                let due = out.begin_step(step);
                let water_m =
                    self.water.as_ref().map_or(Vector3::zeros(), |w| w.current.displacement_m());
                let mut scratch = out.take_scratch();
                for (vehicle, ((vf, plant), trig)) in
                    self.frame.vehicles.iter_mut().zip(&self.plants).zip(&self.trig).enumerate()
                {
                    match (out.observer.as_mut(), self.metrics.as_mut()) {
                        (Some(run), Some(metrics)) => {
                            let nu_r = self.water.as_ref().map(|w| &w.nu_r[vehicle]);
                            let update = run.update(
                                vehicle,
                                plant,
                                &vf.state,
                                trig,
                                step,
                                t_s,
                                &water_m,
                                nu_r,
                                &vf.command,
                                &mut scratch,
                            );
                            metrics.observe(
                                vehicle,
                                t_s,
                                self.dt_s,
                                &update.frame,
                                run.clearances(),
                                vf.saturated,
                                record,
                            );
                            vf.formation = Some(update.frame);
                        }
                        _ => out.sense(vehicle, &vf.state, trig, step, t_s, &mut self.events),
                    }
                }
                // The observer's own decisions (clamp) are not the vehicles'; what the sonar,
                // the geometry and the link say is.
                self.events.extend(scratch.drain(..).filter(|e| {
                    matches!(
                        e.kind,
                        EventKind::ObstacleDetected { .. }
                            | EventKind::CollisionStart
                            | EventKind::CollisionEnd
                            | EventKind::PacketLost
                    )
                }));
                out.put_scratch(scratch);
                if !due {
                    self.apply_outside();
                }
            }
        }
    }

    fn update_peaks(&mut self) {
        for (vf, stats) in self.frame.vehicles.iter().zip(&mut self.stats) {
            let nu = &vf.state.nu;
            let speed_sq = nu[0] * nu[0] + nu[1] * nu[1] + nu[2] * nu[2];
            stats.peak_speed_sq = stats.peak_speed_sq.max(speed_sq);
        }
    }
}

/// The formation controller that holds the structure and the obstacles: the law's, or under
/// outside control the observer's (when there is a structure).
fn formation_run(controller: &mut Controller) -> Option<&mut FormationRun> {
    match controller {
        Controller::Formation(run) => Some(run),
        Controller::Outside(out) => out.observer.as_deref_mut(),
        Controller::OpenLoop(_) => None,
    }
}

/// The controller and metrics of outside control: the observer when there is a structure.
fn outside(
    scenario: &Scenario,
    source: Source,
    n: usize,
) -> (Controller, Option<FormationMetrics>) {
    let sonar = scenario.sonar.unwrap_or_default();
    let (observer, metrics) = match &scenario.structure {
        Some(structure) => {
            let run = FormationRun::new(
                Formation { trapped: None, ..Formation::default() },
                VirtualStructure::new(structure),
                scenario.obstacles.clone(),
                sonar,
                scenario.dt_s,
                n,
                scenario.disturbances.as_ref().and_then(|d| AcousticLink::new(d, scenario.dt_s, n)),
            );
            let metrics = FormationMetrics::new(n, run.n_obstacles(), run.lambda(), structure);
            (Some(Box::new(run)), Some(metrics))
        }
        None => (None, None),
    };
    let out = Outside::new(source, n, scenario.dt_s, observer, &scenario.obstacles, sonar);
    (Controller::Outside(Box::new(out)), metrics)
}

/// Adds `dt_s` to the saturated time of each saturated actuator.
#[inline]
fn accumulate_saturation(stats: &mut VehicleStats, saturated: [bool; 3], dt_s: f64) {
    for (acc, &sat) in stats.saturated_s.iter_mut().zip(&saturated) {
        if sat {
            *acc += dt_s;
        }
    }
}

/// Applies the actuator limits to `wanted` and raises saturation events.
fn apply_command(
    vf: &mut VehicleFrame,
    model: &VehicleModel,
    wanted: Actuators,
    events: &mut Vec<Event>,
    step: u64,
    t_s: f64,
    vehicle: usize,
) {
    let (applied, saturated) = model.saturate(wanted);
    if saturated != vf.saturated {
        events::saturation_changes(events, step, t_s, vehicle, vf.saturated, saturated);
    }
    vf.command = applied;
    vf.saturated = saturated;
}

/// Names of the 12 state components, in (η, ν) order, as in the CSV.
pub const STATE_NAMES: [&str; 12] = [
    "x_m",
    "y_m",
    "z_m",
    "phi_rad",
    "theta_rad",
    "psi_rad",
    "u_mps",
    "v_mps",
    "w_mps",
    "p_radps",
    "q_radps",
    "r_radps",
];
