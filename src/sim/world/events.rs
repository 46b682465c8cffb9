//! Discrete events a run raises: what changed, for whom, and when.

/// One of a vehicle's three actuators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Actuator {
    /// Propeller thrust.
    Thrust,
    /// Stern plane.
    Stern,
    /// Rudder.
    Rudder,
}

const ACTUATORS: [Actuator; 3] = [Actuator::Thrust, Actuator::Stern, Actuator::Rudder];

/// What happened.
#[derive(Debug, Clone, PartialEq)]
pub enum EventKind {
    /// An actuator command reached its limit.
    SaturationStart {
        /// Which actuator.
        actuator: Actuator,
    },
    /// An actuator command came back inside its limit.
    SaturationEnd {
        /// Which actuator.
        actuator: Actuator,
    },
    /// The vehicle's sonar saw an obstacle for the first time (it joins Ω_i).
    ObstacleDetected {
        /// Obstacle index, in scenario order.
        obstacle: usize,
    },
    /// The vehicle touched or entered an obstacle (clearance ≤ 0).
    CollisionStart,
    /// The vehicle is clear of every obstacle again.
    CollisionEnd,
    /// The clamp u_min ≤ u^D ≤ u_max became active.
    ClampStart,
    /// The clamp released.
    ClampEnd,
    /// Assumption 3: the vehicle is declared trapped; u^D = 0 from now on.
    Trapped,
    /// A recalled vehicle (`trapped.policy: surface`) reached the surface.
    Surfaced,
    /// A re-planned vehicle (`trapped.policy: replan`) is back with its node's leader.
    Rejoined,
    /// No external command came in time (`on_timeout: hold`): the last one stays in force.
    CommandHeld,
    /// A sample of the acoustic link due for this vehicle was lost; it keeps the last one.
    PacketLost,
    /// An operator's command applied at this step (`world::operator`), filed under the vehicle
    /// it is about (0 for the formation as a whole).
    Operator {
        /// Its order of arrival.
        seq: u64,
        /// For `add_obstacle`: the obstacle's index.
        obstacle: Option<usize>,
        /// The command.
        command: super::OperatorCommand,
    },
    /// The external controller's own `log` object with its command (compact JSON), filed
    /// under vehicle 0.
    ControllerLog {
        /// The object, as compact JSON text.
        log: String,
    },
}

/// An event at step `step` (time `t_s`) of vehicle `vehicle`.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Step index.
    pub step: u64,
    /// Time [s].
    pub t_s: f64,
    /// Vehicle index.
    pub vehicle: usize,
    /// What happened.
    pub kind: EventKind,
}

/// Pushes a start or end event for every actuator whose saturation flag changed.
pub(super) fn saturation_changes(
    out: &mut Vec<Event>,
    step: u64,
    t_s: f64,
    vehicle: usize,
    before: [bool; 3],
    after: [bool; 3],
) {
    for ((actuator, b), a) in ACTUATORS.into_iter().zip(before).zip(after) {
        let kind = match (b, a) {
            (false, true) => EventKind::SaturationStart { actuator },
            (true, false) => EventKind::SaturationEnd { actuator },
            _ => continue,
        };
        out.push(Event { step, t_s, vehicle, kind });
    }
}
