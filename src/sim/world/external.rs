//! Vehicles driven from outside the world's own control law: by an external controller
//! (`control.kind = "external"`, a command per control period) or by the autopilot on a
//! schedule (`"autopilot"`). Either way, when the scenario has a structure the virtual leaders
//! still move and the formation frame and metrics are computed as under formation control: the
//! paper's controller runs alongside as an observer (default gains, no trapped rule) and its
//! commands are discarded. Without a structure the sonar memory Ω_i is kept here.

use super::events::{Event, EventKind};
use super::formation::FormationRun;
use super::obstacles::{Obstacle, Sonar};
use crate::sim::control::autopilot::{Autopilot, AutopilotGains, Setpoint};
use crate::sim::control::external::{
    AutopilotSchedule, CommandError, External, Level, OnTimeout, VehicleCommand, check_command,
};
use crate::sim::model::{Actuators, EulerTrig, VehicleState};
use nalgebra::Vector3;

/// Where the commands come from.
#[derive(Debug, Clone)]
pub(super) enum Source {
    /// An external controller: one command per `period_steps`.
    External {
        spec: External,
        period_steps: u64,
        /// Whether the world waits for a command at the current step.
        awaiting: bool,
    },
    /// The autopilot's schedule.
    Schedule(AutopilotSchedule),
}

/// One control period's command as the world applied it: what a replay feeds back.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandRecord {
    /// The step the command was taken at (a multiple of the control period).
    pub step: u64,
    /// Per vehicle, the command in force from `step`.
    pub vehicles: Vec<VehicleCommand>,
    /// Whether no command came in time and the last one was held (`on_timeout: hold`).
    pub held: bool,
    /// The controller's `log` object (compact JSON), if it sent one.
    pub log: Option<String>,
}

/// What a controller sees at a control step (`World::observation`).
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Step index k.
    pub step: u64,
    /// t = k·dt [s].
    pub t_s: f64,
    /// Per vehicle, in scenario order.
    pub vehicles: Vec<VehicleObservation>,
}

/// One vehicle as its navigation gives it: the truth, or with an acoustic link the position
/// estimate p̂ and the leader as last received. Attitude and body rates are onboard (true).
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleObservation {
    /// Position [m], NED (p̂ with a link).
    pub position_m: [f64; 3],
    /// (φ, θ, ψ) [rad].
    pub attitude_rad: [f64; 3],
    /// (u, v, w) [m/s], body frame, over ground.
    pub velocity_mps: [f64; 3],
    /// (u_r, v_r, w_r) [m/s], body frame, through the water (a DVL's water track): in a
    /// current only (`None` in still water, where it is `velocity_mps`).
    pub velocity_water_mps: Option<[f64; 3]>,
    /// (p, q, r) [rad/s], body frame.
    pub rates_radps: [f64; 3],
    /// The virtual leader; `None` without a structure.
    pub leader: Option<LeaderObservation>,
    /// The obstacles in the vehicle's sonar memory Ω_i.
    pub detections: Vec<Detection>,
}

/// A virtual leader as last received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderObservation {
    /// P_d [m], NED.
    pub position_m: [f64; 3],
    /// Ṗ_d [m/s], NED.
    pub velocity_mps: [f64; 3],
    /// (0, θ_ld, ψ_ld) [rad]: the path's flight-path angles.
    pub attitude_rad: [f64; 3],
    /// Time since the vessel sampled it [s] (0 without a link).
    pub age_s: f64,
}

/// A known obstacle's closest point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Obstacle index, in scenario order.
    pub obstacle: usize,
    /// Its closest point [m], NED, placed relative to the vehicle's position estimate.
    pub point_m: [f64; 3],
    /// Distance from the vehicle to that point [m].
    pub range_m: f64,
}

/// Per-vehicle sonar memory without a structure (with one, the observer keeps it).
#[derive(Debug, Clone)]
struct SonarMemory {
    obstacles: Vec<Obstacle>,
    sonar: Sonar,
    detected: Vec<u64>,
    in_collision: Vec<bool>,
}

/// The world's state for outside control.
#[derive(Debug, Clone)]
pub(super) struct Outside {
    pub(super) source: Source,
    /// Per vehicle, the command in force (before limits).
    in_force: Vec<VehicleCommand>,
    /// Per vehicle, when set-points are flown.
    autopilots: Vec<Autopilot>,
    /// The formation observer (with a structure).
    pub(super) observer: Option<Box<FormationRun>>,
    sonar: Option<SonarMemory>,
    /// Every command taken (external control only).
    log: Vec<CommandRecord>,
    /// Scratch for the observer's events.
    scratch: Vec<Event>,
}

impl Outside {
    pub(super) fn new(
        source: Source,
        n: usize,
        dt_s: f64,
        observer: Option<Box<FormationRun>>,
        obstacles: &[Obstacle],
        sonar: Sonar,
    ) -> Self {
        let gains: Option<&AutopilotGains> = match &source {
            Source::External { spec, .. } if spec.level == Level::Autopilot => {
                Some(&spec.autopilot)
            }
            Source::External { .. } => None,
            Source::Schedule(s) => Some(&s.autopilot),
        };
        let autopilots = gains.map_or_else(Vec::new, |g| vec![Autopilot::new(g, dt_s); n]);
        let sonar = observer.is_none().then(|| SonarMemory {
            obstacles: obstacles.to_vec(),
            sonar,
            detected: vec![0; n],
            in_collision: vec![false; n],
        });
        Self {
            source,
            in_force: vec![VehicleCommand::Actuators(Actuators::default()); n],
            autopilots,
            observer,
            sonar,
            log: Vec::new(),
            scratch: Vec::new(),
        }
    }

    /// Whether a command is due and not yet supplied.
    pub(super) fn awaiting(&self) -> bool {
        matches!(self.source, Source::External { awaiting: true, .. })
    }

    /// The external spec, if the commands come from a controller.
    pub(super) fn external(&self) -> Option<&External> {
        match &self.source {
            Source::External { spec, .. } => Some(spec),
            Source::Schedule(_) => None,
        }
    }

    /// Steps per control period (1 for a schedule: the autopilot acts every step).
    pub(super) fn period_steps(&self) -> u64 {
        match &self.source {
            Source::External { period_steps, .. } => *period_steps,
            Source::Schedule(_) => 1,
        }
    }

    /// Whether set-points are flown (the autopilot's schedule, or level `autopilot`).
    pub(super) fn flies_setpoints(&self) -> bool {
        !self.autopilots.is_empty()
    }

    /// The commands taken so far.
    pub(super) fn log(&self) -> &[CommandRecord] {
        &self.log
    }

    /// Marks a command due at `step` if it is a control step; returns whether it is.
    pub(super) fn begin_step(&mut self, step: u64) -> bool {
        match &mut self.source {
            Source::External { period_steps, awaiting, .. } => {
                *awaiting = step.is_multiple_of(*period_steps);
                *awaiting
            }
            Source::Schedule(_) => false,
        }
    }

    /// Takes the controller's command for `step`. Nothing changes on an error.
    pub(super) fn take(
        &mut self,
        step: u64,
        commands: &[VehicleCommand],
        log: Option<String>,
    ) -> Result<(), CommandError> {
        let Source::External { spec, awaiting, .. } = &mut self.source else {
            return Err(CommandError::new("(root)", "this run is not under external control"));
        };
        if !*awaiting {
            return Err(CommandError::new("step", "no command is due now"));
        }
        if commands.len() != self.in_force.len() {
            return Err(CommandError::new(
                "vehicles",
                format!("expected {} vehicles, got {}", self.in_force.len(), commands.len()),
            ));
        }
        for (i, c) in commands.iter().enumerate() {
            check_command(spec.level, i, c)?;
        }
        *awaiting = false;
        self.in_force.copy_from_slice(commands);
        self.log.push(CommandRecord { step, vehicles: commands.to_vec(), held: false, log });
        Ok(())
    }

    /// No command came in time: under `hold`, keeps the one in force and returns true;
    /// under `fail`, returns false and changes nothing.
    pub(super) fn hold(&mut self, step: u64) -> bool {
        let Source::External { spec, awaiting, .. } = &mut self.source else { return false };
        if !*awaiting || spec.on_timeout != OnTimeout::Hold {
            return false;
        }
        *awaiting = false;
        self.log.push(CommandRecord {
            step,
            vehicles: self.in_force.clone(),
            held: true,
            log: None,
        });
        true
    }

    /// Vehicle `i`'s wanted command for the step from `t_s` (before the limits).
    pub(super) fn wanted(
        &mut self,
        i: usize,
        plant: &crate::sim::model::Plant,
        state: &VehicleState,
        t_s: f64,
    ) -> Actuators {
        let setpoint: Setpoint = match (&self.source, self.in_force[i]) {
            (Source::Schedule(s), _) => match s.setpoint_at(i, t_s) {
                Some(sp) => sp,
                None => return Actuators::default(),
            },
            (Source::External { .. }, VehicleCommand::Actuators(a)) => return a,
            (Source::External { .. }, VehicleCommand::Setpoint(sp)) => sp,
        };
        self.autopilots[i].command(plant, state, &setpoint)
    }

    /// The set-point in force for vehicle `i`, when set-points are flown.
    pub(super) fn setpoint(&self, i: usize, t_s: f64) -> Option<Setpoint> {
        match (&self.source, self.in_force[i]) {
            (Source::Schedule(s), _) => s.setpoint_at(i, t_s),
            (Source::External { .. }, VehicleCommand::Setpoint(sp)) => Some(sp),
            (Source::External { .. }, VehicleCommand::Actuators(_)) => None,
        }
    }

    /// The sonar memory without a structure: Ω_i grows, collisions start and end.
    pub(super) fn sense(
        &mut self,
        i: usize,
        state: &VehicleState,
        trig: &EulerTrig,
        step: u64,
        t_s: f64,
        events: &mut Vec<Event>,
    ) {
        let Some(m) = self.sonar.as_mut() else { return };
        let p = Vector3::new(state.eta[0], state.eta[1], state.eta[2]);
        let r_nb = trig.rotation();
        let mut colliding = false;
        for (k, obstacle) in m.obstacles.iter().enumerate() {
            let closest = obstacle.closest(&p);
            colliding |= closest.clearance_m <= 0.0;
            let bit = 1u64 << k;
            if m.detected[i] & bit == 0 && m.sonar.sees(&p, &r_nb, &closest) {
                m.detected[i] |= bit;
                events.push(Event {
                    step,
                    t_s,
                    vehicle: i,
                    kind: EventKind::ObstacleDetected { obstacle: k },
                });
            }
        }
        if colliding != m.in_collision[i] {
            m.in_collision[i] = colliding;
            let kind = if colliding { EventKind::CollisionStart } else { EventKind::CollisionEnd };
            events.push(Event { step, t_s, vehicle: i, kind });
        }
    }

    /// Scratch for the observer's events (taken and given back by the world).
    pub(super) fn take_scratch(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.scratch)
    }

    /// Gives the scratch back.
    pub(super) fn put_scratch(&mut self, mut scratch: Vec<Event>) {
        scratch.clear();
        self.scratch = scratch;
    }

    /// Vehicle `i`'s observation at `t_s`; `detected_mask` from the observer's frame when there
    /// is one.
    pub(super) fn observe(
        &self,
        i: usize,
        state: &VehicleState,
        t_s: f64,
        detected_mask: Option<u64>,
    ) -> VehicleObservation {
        let truth = Vector3::new(state.eta[0], state.eta[1], state.eta[2]);
        let (position, leader, obstacles): (Vector3<f64>, _, &[Obstacle]) = match &self.observer {
            Some(run) => {
                let (position, leader) = run.seen(i, t_s, &truth);
                (position, Some(leader), run.obstacles())
            }
            None => (truth, None, self.sonar.as_ref().map_or(&[][..], |m| &m.obstacles[..])),
        };
        let mask =
            detected_mask.or_else(|| self.sonar.as_ref().map(|m| m.detected[i])).unwrap_or(0);
        let delta = position - truth;
        let detections = obstacles
            .iter()
            .enumerate()
            .filter(|(k, _)| mask & (1u64 << k) != 0)
            .map(|(k, o)| {
                let closest = o.closest(&truth);
                Detection {
                    obstacle: k,
                    point_m: (closest.point + delta).into(),
                    range_m: (closest.point - truth).norm(),
                }
            })
            .collect();
        let e = &state.eta;
        let nu = &state.nu;
        VehicleObservation {
            position_m: position.into(),
            attitude_rad: [e[3], e[4], e[5]],
            velocity_mps: [nu[0], nu[1], nu[2]],
            velocity_water_mps: None,
            rates_radps: [nu[3], nu[4], nu[5]],
            leader,
            detections,
        }
    }
}
