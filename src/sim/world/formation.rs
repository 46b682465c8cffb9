//! The formation controller at work in a world: per vehicle, the sonar memory Ω_i, the
//! command filters, Assumption 3's trigger, and the events they raise. The control law itself
//! is `control::formation`; this module feeds it leaders, obstacles and time.

use super::FormationFrame;
use super::current_observer::CurrentObserver;
use super::events::{Event, EventKind};
use super::external::LeaderObservation;
use super::obstacles::{Obstacle, Sonar};
use super::prediction;
use super::recovery::{DETOUR_MARGIN_M, Recall, Replan, plan_detour};
use super::structure::VirtualStructure;
use crate::sim::control::CommandFilter;
use crate::sim::control::formation::{
    Derivatives, Formation, LawConfig, LawEval, LeaderMotion, TrappedPolicy, VelocitySource,
    evaluate, fin_command,
};
use crate::sim::disturbance::Navigation;
use crate::sim::disturbance::link::{AcousticLink, Vessel};
use crate::sim::model::{Actuators, EulerTrig, Plant, VehicleState};
use nalgebra::{Matrix2, Vector2, Vector3, Vector6};

/// Step of the directional derivative in `differentiated` mode [s].
const DIFFERENTIATION_STEP_S: f64 = 1e-5;

/// Per-vehicle controller state.
#[derive(Debug, Clone)]
struct VehicleControl {
    filter_q: Option<CommandFilter>,
    filter_r: Option<CommandFilter>,
    detected_mask: u64,
    in_collision: bool,
    clamp_active: bool,
    trapped: bool,
    /// Since when the trapped condition has held [s].
    trapped_since_s: Option<f64>,
    /// The current observer (`velocity_source: estimated` only).
    observer: CurrentObserver,
    /// When Assumption 3 declared it trapped [s].
    trapped_at_s: Option<f64>,
    /// Its way to the surface (`trapped.policy: surface`, once trapped).
    recall: Option<Box<Recall>>,
    /// When it reached the surface [s].
    surfaced_at_s: Option<f64>,
    /// Its re-planned leader (`trapped.policy: replan`, once trapped, until it rejoins).
    replan: Option<Box<Replan>>,
    /// When it rejoined its node after a re-plan [s].
    rejoined_at_s: Option<f64>,
    /// When the operator recalled it [s].
    recalled_at_s: Option<f64>,
}

/// The formation controller of a world.
#[derive(Debug, Clone)]
pub(super) struct FormationRun {
    spec: Formation,
    structure: VirtualStructure,
    obstacles: Vec<Obstacle>,
    sonar: Sonar,
    dt_s: f64,
    vehicles: Vec<VehicleControl>,
    /// Scratch: closest points of the known obstacles (reused, no allocation per step).
    points: Vec<Vector3<f64>>,
    /// The last updated vehicle's clearance to each obstacle [m].
    clearances: Vec<f64>,
    /// What the vehicles know, when it is not the truth (`disturbances`); `None`: the true
    /// state and leader, every step.
    link: Option<AcousticLink>,
    /// Scratch: `points` as the controller places them, at p̂ + (point − p).
    nav_points: Vec<Vector3<f64>>,
    /// Scratch: with a link, the law at the true state and leader (for the frame).
    truth: LawEval,
    /// The vessel following the centroid: the step it was last placed at, and where.
    vessel_at: (Option<u64>, Vector3<f64>),
    /// Bit k set: obstacle k is in the water (the scenario's from the start; an operator's
    /// from its step until removed). An absent one is skipped: clearance +∞, never sensed.
    present: u64,
}

/// What one vehicle's control update gives the world.
pub(super) struct VehicleUpdate {
    /// The command before the actuator limits.
    pub wanted: Actuators,
    /// Frame quantities.
    pub frame: FormationFrame,
}

impl FormationRun {
    pub(super) fn new(
        spec: Formation,
        structure: VirtualStructure,
        obstacles: Vec<Obstacle>,
        sonar: Sonar,
        dt_s: f64,
        n_vehicles: usize,
        link: Option<AcousticLink>,
    ) -> Self {
        let vc = VehicleControl {
            filter_q: None,
            filter_r: None,
            detected_mask: 0,
            in_collision: false,
            clamp_active: false,
            trapped: false,
            trapped_since_s: None,
            observer: CurrentObserver::default(),
            trapped_at_s: None,
            recall: None,
            surfaced_at_s: None,
            replan: None,
            rejoined_at_s: None,
            recalled_at_s: None,
        };
        let n_obstacles = obstacles.len();
        Self {
            spec,
            structure,
            obstacles,
            sonar,
            dt_s,
            vehicles: vec![vc; n_vehicles],
            points: Vec::with_capacity(n_obstacles),
            clearances: Vec::with_capacity(n_obstacles),
            link,
            nav_points: Vec::with_capacity(n_obstacles),
            truth: LawEval::default(),
            vessel_at: (None, Vector3::zeros()),
            present: if n_obstacles >= 64 { u64::MAX } else { (1u64 << n_obstacles) - 1 },
        }
    }

    /// The operator's recall of vehicle `i`, at `p_m` heading `psi_rad`: the vessel brings it
    /// to the surface as `trapped.policy: surface` does (a vehicle recalled already, or
    /// recalled by that policy, goes on as it was). A re-plan in progress is dropped.
    pub(super) fn recall(&mut self, i: usize, p_m: &Vector3<f64>, psi_rad: f64, t_s: f64) {
        let vc = &mut self.vehicles[i];
        if vc.recall.is_some() {
            return;
        }
        let nearest = nearest_known(&self.obstacles, vc.detected_mask, p_m);
        vc.replan = None;
        let recall = Recall::new(p_m, psi_rad, nearest.as_ref().map(|(_, q)| q), self.dt_s);
        vc.recall = Some(Box::new(recall));
        vc.recalled_at_s = Some(t_s);
    }

    /// When the operator recalled vehicle `i` [s].
    pub(super) fn recalled_s(&self, i: usize) -> Option<f64> {
        self.vehicles[i].recalled_at_s
    }

    /// The structure, for the operator's `set_node` and `append_motion`.
    pub(super) fn structure_mut(&mut self) -> &mut VirtualStructure {
        &mut self.structure
    }

    /// Gives an operator's obstacle its index (the next), absent until [`Self::show_obstacle`].
    pub(super) fn reserve_obstacle(&mut self, obstacle: Obstacle) -> usize {
        self.obstacles.push(obstacle);
        self.obstacles.len() - 1
    }

    /// Takes back the last reserved obstacle (its command could not be kept).
    pub(super) fn unreserve_obstacle(&mut self) {
        self.obstacles.pop();
    }

    /// Obstacle `k` is in the water from now on.
    pub(super) fn show_obstacle(&mut self, k: usize) {
        self.present |= 1u64 << k;
    }

    /// Obstacle `k` is gone: nobody senses it or is repelled by it from now on.
    pub(super) fn remove_obstacle(&mut self, k: usize) {
        let bit = 1u64 << k;
        self.present &= !bit;
        for vc in &mut self.vehicles {
            vc.detected_mask &= !bit;
        }
    }

    /// Vehicle `i`'s Remark 4 times: when it was trapped, reached the surface, rejoined its
    /// node [s].
    pub(super) fn trap_times(&self, i: usize) -> (Option<f64>, Option<f64>, Option<f64>) {
        let vc = &self.vehicles[i];
        (vc.trapped_at_s, vc.surfaced_at_s, vc.rejoined_at_s)
    }

    /// The link's samples sent after the launch one and lost, over all vehicles; `None`
    /// without a link.
    pub(super) fn packet_counts(&self) -> Option<(u64, u64)> {
        self.link.as_ref().map(AcousticLink::packet_counts)
    }

    /// Vehicle `i`'s navigation at its last update; `None` when it knows the truth.
    pub(super) fn navigation(&self, i: usize) -> Option<Navigation> {
        self.link.as_ref().map(|l| l.navigation(i))
    }

    /// The obstacles.
    pub(super) fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// What vehicle `i`, truly at `truth_m`, knows at `t_s` after its last update: its position
    /// (p̂ with a link) and its leader (as last received, with its age).
    pub(super) fn seen(
        &self,
        i: usize,
        t_s: f64,
        truth_m: &Vector3<f64>,
    ) -> (Vector3<f64>, LeaderObservation) {
        match self.navigation(i) {
            Some(nav) => {
                let (theta, psi) = nav.leader_angles_rad;
                let leader = LeaderObservation {
                    position_m: nav.leader_m.into(),
                    velocity_mps: nav.leader_velocity_mps.into(),
                    attitude_rad: [0.0, theta, psi],
                    age_s: t_s - nav.sample_taken_s,
                };
                (nav.position_m, leader)
            }
            None => {
                let l = self.structure.leader(i, t_s);
                let leader = LeaderObservation {
                    position_m: l.position.into(),
                    velocity_mps: l.velocity.into(),
                    attitude_rad: [0.0, l.theta, l.psi],
                    age_s: 0.0,
                };
                (*truth_m, leader)
            }
        }
    }

    /// The theorem's λ (Eq. 30) for the gains in force at t = 0 for vehicle 0's leader.
    pub(super) fn lambda(&self) -> f64 {
        let s = self.spec.gain_schedule.factor(self.structure.leader(0, 0.0).u);
        self.spec.gains.scaled(s).lambda()
    }

    /// Number of obstacles.
    pub(super) fn n_obstacles(&self) -> usize {
        self.obstacles.len()
    }

    /// The clearance to each obstacle of the vehicle last passed to `update` [m].
    pub(super) fn clearances(&self) -> &[f64] {
        &self.clearances
    }

    /// Vehicle `i`'s current estimate v̂_c [m/s], NED; `None` unless `velocity_source` is
    /// `estimated`.
    pub(super) fn estimated_current_mps(&self, i: usize) -> Option<Vector3<f64>> {
        (self.spec.velocity_source == VelocitySource::Estimated)
            .then(|| self.vehicles[i].observer.current_mps())
    }

    /// Computes vehicle `i`'s command at `t_s` and advances its filters past it; `trig` is the
    /// trig of `state`'s attitude, `water_m` the current's displacement D(t) (for dead
    /// reckoning through the water), `nu_r` its true velocity through the water in a current
    /// (`None`: still water), `held` the command in force over the last step.
    ///
    /// With an acoustic link the law runs on the perceived leader and position (module
    /// `disturbance::link`), while the frame it returns holds the law evaluated at the true
    /// state and leader: the formation's true errors. The sonar is onboard: always true.
    #[allow(
        clippy::too_many_arguments,
        reason = "one call site (`World::step`), every argument a distinct per-step input"
    )]
    pub(super) fn update(
        &mut self,
        i: usize,
        plant: &Plant,
        state: &VehicleState,
        trig: &EulerTrig,
        step: u64,
        t_s: f64,
        water_m: &Vector3<f64>,
        nu_r: Option<&Vector6<f64>>,
        held: &Actuators,
        events: &mut Vec<Event>,
    ) -> VehicleUpdate {
        let leader = self.structure.leader(i, t_s);
        // What the law knows of the velocity through the water (`docs/currents.md`).
        let known_nu_r = match self.spec.velocity_source {
            VelocitySource::Ground => None,
            VelocitySource::Water => nu_r.copied(),
            VelocitySource::Estimated => {
                Some(self.vehicles[i].observer.update(plant, state, trig, held, self.dt_s))
            }
        };
        let known_nu_r = known_nu_r.as_ref();
        let p = Vector3::new(state.eta[0], state.eta[1], state.eta[2]);
        let r_nb = trig.rotation();
        let push =
            |events: &mut Vec<Event>, kind| events.push(Event { step, t_s, vehicle: i, kind });
        // Remark 4's re-plan: past its back-off, a re-planned vehicle follows its new leader
        // until it rejoins.
        let detouring = self.vehicles[i].replan.as_mut().filter(|r| !r.backing_off());
        let leader = match detouring.map(|r| r.advance(self.dt_s, &leader)) {
            None => leader,
            Some(Some(replanned)) => replanned,
            Some(None) => {
                let vc = &mut self.vehicles[i];
                vc.replan = None;
                vc.rejoined_at_s = Some(t_s);
                push(events, EventKind::Rejoined);
                leader
            }
        };

        // Sonar: Ω_i only grows ("up to time t"); clearances to every obstacle for the metrics.
        let vc = &mut self.vehicles[i];
        self.clearances.clear();
        let mut min_clearance = f64::INFINITY;
        let mut colliding = false;
        self.points.clear();
        for (k, obstacle) in self.obstacles.iter().enumerate() {
            let bit = 1u64 << k;
            if self.present & bit == 0 {
                self.clearances.push(f64::INFINITY);
                continue;
            }
            let closest = obstacle.closest(&p);
            self.clearances.push(closest.clearance_m);
            min_clearance = min_clearance.min(closest.clearance_m);
            colliding |= closest.clearance_m <= 0.0;
            if vc.detected_mask & bit == 0 && self.sonar.sees(&p, &r_nb, &closest) {
                vc.detected_mask |= bit;
                push(events, EventKind::ObstacleDetected { obstacle: k });
            }
            if vc.detected_mask & bit != 0 {
                self.points.push(closest.point);
            }
        }
        if colliding != vc.in_collision {
            vc.in_collision = colliding;
            push(
                events,
                if colliding { EventKind::CollisionStart } else { EventKind::CollisionEnd },
            );
        }

        let trapped = vc.trapped;
        // With a link, the law acts on what the vehicle knows, and the frame gets the truth.
        let eval = if self.link.is_some() {
            let water = (water_m, known_nu_r);
            self.evaluate_perceived(i, plant, state, trig, step, t_s, &leader, water, events)
        } else {
            let cfg = self.config(&leader, trapped);
            evaluate(&cfg, plant, state, trig, &leader, &self.points, known_nu_r)
        };
        let u_r_mps = known_nu_r.map_or(state.nu[0], |nu_r| nu_r[0]);

        let wanted = match self.spec.derivatives {
            // Assumption 3: the vessel sets u^D = 0 for a trapped vehicle and takes it over (a new
            // leader, or recovery). The laws need u > 0 (Assumption 1), so the vehicle is not
            // steered to a stop: thrust and fins go to zero and it coasts (`coast`), or it is
            // recalled to the surface on the autopilot (`surface`, Remark 4).
            // The operator's recall takes the vehicle over as the `surface` policy does.
            _ if trapped || self.vehicles[i].recall.is_some() => {
                match self.vehicles[i].recall.as_mut() {
                    None => self.vehicles[i]
                        .replan
                        .as_mut()
                        .and_then(|r| r.back_off_command(plant, state))
                        .unwrap_or_default(),
                    Some(recall) => {
                        let (command, surfaced) = recall.command(plant, state);
                        if surfaced {
                            self.vehicles[i].surfaced_at_s = Some(t_s);
                            push(events, EventKind::Surfaced);
                        }
                        command
                    }
                }
            }
            Derivatives::CommandFilter => {
                let omega = self.spec.command_filter.omega_radps;
                let zeta = self.spec.command_filter.zeta;
                let dt = self.dt_s;
                let vc = &mut self.vehicles[i];
                let fq = vc
                    .filter_q
                    .get_or_insert_with(|| CommandFilter::new(omega, zeta, dt, eval.alpha_q));
                let fr = vc
                    .filter_r
                    .get_or_insert_with(|| CommandFilter::new(omega, zeta, dt, eval.r_ref));
                let (aq, rr) = (fq.derivative(), fr.derivative());
                fq.advance(eval.alpha_q);
                fr.advance(eval.r_ref);
                fin_command(plant, u_r_mps, &eval, aq, rr)
            }
            Derivatives::Differentiated => {
                self.differentiated(i, plant, state, t_s, &eval, trapped)
            }
        };

        let vc = &mut self.vehicles[i];
        if eval.u_d_clamped != vc.clamp_active {
            vc.clamp_active = eval.u_d_clamped;
            push(
                events,
                if eval.u_d_clamped { EventKind::ClampStart } else { EventKind::ClampEnd },
            );
        }
        // Remark 4's re-plan: backed off out of the potential's reach, it gets its detour (none
        // possible: it stays trapped and coasts).
        if let Some(r) = vc.replan.as_mut().filter(|r| r.backing_off()) {
            let reach = self.spec.potential.reach_m();
            if self.clearances[r.obstacle] >= reach + DETOUR_MARGIN_M {
                let node = self.structure.leader(i, t_s);
                match plan_detour(&p, &node.position, &self.obstacles[r.obstacle], reach) {
                    Some(w) => {
                        r.begin_detour(&p, w);
                        vc.trapped = false;
                    }
                    None => vc.replan = None,
                }
            }
        }
        // Assumption 3: trapped once r_e has stayed above the threshold while a potential acts
        // (not while the vessel re-plans the vehicle: it is steering it).
        if let Some(rule) = self.spec.trapped
            && !vc.trapped
            && vc.replan.is_none()
            && vc.recall.is_none()
        {
            if eval.r_e > rule.range_m && eval.potential_sum > 0.0 {
                let since = *vc.trapped_since_s.get_or_insert(t_s);
                if t_s - since > rule.duration_s {
                    vc.trapped = true;
                    vc.trapped_at_s = Some(t_s);
                    push(events, EventKind::Trapped);
                    match rule.policy {
                        TrappedPolicy::Coast => {}
                        TrappedPolicy::Surface => {
                            let nearest = nearest_known(&self.obstacles, vc.detected_mask, &p);
                            let q = nearest.as_ref().map(|(_, q)| q);
                            vc.recall = Some(Box::new(Recall::new(&p, state.eta[5], q, self.dt_s)));
                        }
                        TrappedPolicy::Replan => {
                            // Around the nearest obstacle it knows, once it has backed off.
                            let nearest = nearest_known(&self.obstacles, vc.detected_mask, &p);
                            if let Some((k, q)) = nearest {
                                let node = self.structure.leader(i, t_s);
                                let motion = (node.u, self.spec.gains.c_m);
                                let r = Replan::new(k, &p, state.eta[5], &q, motion, self.dt_s);
                                vc.replan = Some(Box::new(r));
                            }
                        }
                    }
                }
            } else {
                vc.trapped_since_s = None;
            }
        }

        let mut frame = frame_of(&eval, &leader, min_clearance, vc.detected_mask, vc.trapped);
        if self.link.is_some() {
            frame =
                frame_of(&self.truth, &leader, min_clearance, frame.detected_mask, frame.trapped);
        }
        VehicleUpdate { wanted, frame }
    }

    /// The law on vehicle `i`'s perceived data (held leader, position estimate p̂ = p + δ,
    /// sonar points moved by δ: the sonar measures relative to the vehicle), and on the truth.
    /// Returns the former and keeps the latter in `self.truth`. Out of line: the link-free
    /// update stays as compact as it was. `water`: D(t) and the ν_r the law knows.
    #[inline(never)]
    #[allow(clippy::too_many_arguments, reason = "`update`'s inputs, passed on as they are")]
    fn evaluate_perceived(
        &mut self,
        i: usize,
        plant: &Plant,
        state: &VehicleState,
        trig: &EulerTrig,
        step: u64,
        t_s: f64,
        leader: &LeaderMotion,
        (water_m, nu_r): (&Vector3<f64>, Option<&Vector6<f64>>),
        events: &mut Vec<Event>,
    ) -> LawEval {
        let p = Vector3::new(state.eta[0], state.eta[1], state.eta[2]);
        let link = self.link.as_ref().expect("called with a link");
        let vessel_m = match link.vessel() {
            None => Vector3::zeros(),
            Some(Vessel::Fixed(at)) => at,
            Some(Vessel::Centroid) => {
                if self.vessel_at.0 != Some(step) {
                    let n = self.vehicles.len();
                    let sum: Vector3<f64> =
                        (0..n).map(|j| self.structure.leader(j, t_s).position).sum();
                    let c = sum / n as f64;
                    self.vessel_at = (Some(step), Vector3::new(c.x, c.y, 0.0));
                }
                self.vessel_at.1
            }
        };
        let link = self.link.as_mut().expect("called with a link");
        let seen = link.perceive(i, step, t_s, &p, leader, water_m, &vessel_m);
        if seen.lost {
            events.push(Event { step, t_s, vehicle: i, kind: EventKind::PacketLost });
        }
        let (held, delta) = (seen.leader, seen.delta_m);
        let taken_s = link.navigation(i).sample_taken_s;
        let mode = self.spec.leader_prediction;
        let nav_leader = prediction::predict(mode, &self.structure, i, &held, taken_s, t_s);
        let mut nav_state = *state;
        for k in 0..3 {
            nav_state.eta[k] += delta[k];
        }
        self.nav_points.clear();
        self.nav_points.extend(self.points.iter().map(|q| q + delta));
        let trapped = self.vehicles[i].trapped;
        let cfg = self.config(&nav_leader, trapped);
        let eval = evaluate(&cfg, plant, &nav_state, trig, &nav_leader, &self.nav_points, nu_r);
        self.truth = evaluate(&cfg, plant, state, trig, leader, &self.points, nu_r);
        eval
    }

    fn config<'a>(&'a self, leader: &LeaderMotion, trapped: bool) -> LawConfig<'a> {
        let s = self.spec.gain_schedule.factor(leader.u);
        LawConfig {
            gains: self.spec.gains.scaled(s),
            mode: self.spec.mode,
            potential: &self.spec.potential,
            u_min: self.spec.u_min_mps.unwrap_or(f64::NEG_INFINITY),
            u_max: self.spec.u_max_mps.unwrap_or(f64::INFINITY),
            trapped,
        }
    }

    /// Verification mode: α̇_q and ṙ_ref as directional derivatives of (α_q, r_ref)(x, t)
    /// along ẋ, which is affine in the fin angles, ẋ = ẋ₀ + c_s δs + c_r δr; Eqs. (27)–(28) are
    /// then a 2×2 linear system in (δs, δr), solved exactly. Still water only: ẋ is the
    /// still-water plant's (`velocity_source` does not apply).
    fn differentiated(
        &self,
        i: usize,
        plant: &Plant,
        state: &VehicleState,
        t_s: f64,
        eval: &LawEval,
        trapped: bool,
    ) -> Actuators {
        let mask = self.vehicles[i].detected_mask;
        let alpha = |s: &VehicleState, t: f64| -> Vector2<f64> {
            let leader = self.structure.leader(i, t);
            let p = Vector3::new(s.eta[0], s.eta[1], s.eta[2]);
            let points: Vec<Vector3<f64>> = self
                .obstacles
                .iter()
                .enumerate()
                .filter(|(k, _)| mask & (1u64 << k) != 0)
                .map(|(_, o)| o.closest(&p).point)
                .collect();
            let trig = EulerTrig::of(&s.eta);
            let cfg = self.config(&leader, trapped);
            let e = evaluate(&cfg, plant, s, &trig, &leader, &points, None);
            Vector2::new(e.alpha_q, e.r_ref)
        };
        let h = DIFFERENTIATION_STEP_S;
        let along = |d_eta: Vector6<f64>, d_nu: Vector6<f64>, dt: f64| -> Vector2<f64> {
            let plus = VehicleState { eta: state.eta + d_eta * h, nu: state.nu + d_nu * h };
            let minus = VehicleState { eta: state.eta - d_eta * h, nu: state.nu - d_nu * h };
            (alpha(&plus, t_s + dt * h) - alpha(&minus, t_s - dt * h)) / (2.0 * h)
        };
        let x0 = plant.state_dot(
            state,
            &Actuators { thrust_n: eval.thrust_n, stern_rad: 0.0, rudder_rad: 0.0 },
        );
        let (c_s, c_r) = plant.fin_columns(state.nu[0]);
        let d0 = along(x0.eta, x0.nu, 1.0);
        let d_s = along(Vector6::zeros(), c_s, 0.0);
        let d_r = along(Vector6::zeros(), c_r, 0.0);
        // q̇ = f_q + c_s,q δs + c_r,q δr must equal α̇_q(δ) + g_q; likewise ṙ = ṙ_ref(δ) + g_r.
        let m = Matrix2::new(c_s[4] - d_s[0], c_r[4] - d_r[0], c_s[5] - d_s[1], c_r[5] - d_r[1]);
        let rhs = Vector2::new(d0[0] - eval.f_q + eval.g_q, d0[1] - eval.f_r + eval.g_r);
        let delta = m.try_inverse().map(|inv| inv * rhs).unwrap_or_else(Vector2::zeros);
        let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
        Actuators {
            thrust_n: eval.thrust_wanted_n,
            stern_rad: finite(delta[0]),
            rudder_rad: finite(delta[1]),
        }
    }
}

/// The obstacle of `known` (a sonar memory Ω_i) nearest to `p_m`: its index and closest point.
fn nearest_known(
    obstacles: &[Obstacle],
    known: u64,
    p_m: &Vector3<f64>,
) -> Option<(usize, Vector3<f64>)> {
    (0..obstacles.len())
        .filter(|k| known & (1u64 << k) != 0)
        .map(|k| (k, obstacles[k].closest(p_m)))
        .min_by(|(_, a), (_, b)| a.clearance_m.total_cmp(&b.clearance_m))
        .map(|(k, c)| (k, c.point))
}

fn frame_of(
    eval: &LawEval,
    leader: &LeaderMotion,
    clearance_m: f64,
    detected_mask: u64,
    trapped: bool,
) -> FormationFrame {
    FormationFrame {
        leader_m: [leader.position.x, leader.position.y, leader.position.z],
        leader_u_mps: leader.u,
        leader_theta_rad: leader.theta,
        leader_psi_rad: leader.psi,
        u_l_mps: eval.u_l,
        theta_l_rad: eval.theta_l,
        psi_l_rad: eval.psi_l,
        u_d_mps: eval.u_d,
        r_e_m: eval.r_e,
        range_error_m: eval.range_error,
        u_le_mps: eval.u_le,
        theta_le_rad: eval.theta_le,
        psi_le_rad: eval.psi_le,
        e_q_radps: eval.e_q,
        e_r_radps: eval.e_r,
        v2: eval.v2,
        clearance_m,
        detected_mask,
        u_d_clamped: eval.u_d_clamped,
        trapped,
    }
}
