//! Stepping one session: a worker takes it from the ready FIFO, steps one chunk
//! (`chunk_vehicle_steps` vehicle-steps, or up to its pace) inside `catch_unwind`, appends the
//! recorded frames and events to its log, and puts it back at the end of the FIFO, in the
//! timer until its next frame is due (paced and ahead of its pace), or nowhere (paused: parked).

use super::LocalPool;
use crate::engine::control::{Awaiting, ChunkControl, record_taken, replay_next};
use crate::engine::log::{EndInfo, Pending};
use crate::engine::session::Session;
use crate::lifecycle::SessionStatus;
use crate::sim::world::{SimError, World};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Longest a paced session sleeps between two looks at it (so that cancel and pause are seen
/// promptly even at a slow pace).
const MAX_PACE_SLEEP: Duration = Duration::from_millis(100);

/// How often, in steps, a chunk looks at the cancel flag.
const CANCEL_CHECK_EVERY: u64 = 1024;

/// How a chunk ended.
enum ChunkEnd {
    /// Reached the target step; more to do.
    Continue,
    /// The run reached its duration.
    Done,
    /// The cancel flag was raised.
    Cancelled,
    /// The simulation diverged.
    Failed(SimError),
    /// An external controller's command is due (the step's frame is not recorded yet).
    AwaitCommand,
}

/// Steps `world` up to step `target` (or its end), collecting recorded frames and events
/// exactly as `run::run_scenario` records them. Under external control it stops where a
/// command is due (the step's frame and events wait for it in `ctl`), unless `ctl` replays a
/// command log.
fn run_chunk(
    world: &mut World,
    target: u64,
    (cancel, operator): (&AtomicBool, &AtomicBool),
    out: &mut Vec<Pending>,
    ctl: Option<&mut ChunkControl>,
) -> ChunkEnd {
    let mut ctl = ctl;
    loop {
        if world.awaiting_command() {
            let Some(c) = ctl.as_deref_mut() else { return ChunkEnd::AwaitCommand };
            let Some(replay) = c.replay.as_mut() else { return ChunkEnd::AwaitCommand };
            if let Err(reason) = replay_next(world, replay) {
                return ChunkEnd::Failed(SimError::Controller(reason));
            }
            record_taken(world, &mut c.step_events, out);
        }
        if world.frame().step >= target || world.is_done() {
            break;
        }
        if let Err(e) = world.step() {
            return ChunkEnd::Failed(e);
        }
        match ctl.as_deref_mut() {
            // The frame carries the command taken at this step: recorded with it.
            Some(c) if world.awaiting_command() => c.step_events.extend_from_slice(world.events()),
            _ => {
                if world.is_record_step() {
                    out.push(Pending::Frame(world.frame().clone()));
                }
                out.extend(world.events().iter().cloned().map(Pending::Event));
            }
        }
        if world.frame().step.is_multiple_of(CANCEL_CHECK_EVERY) && cancel.load(Ordering::Relaxed) {
            return ChunkEnd::Cancelled;
        }
        // An operator's command waits: hand the world back at this step boundary.
        if operator.load(Ordering::Relaxed) {
            break;
        }
    }
    if world.is_done() { ChunkEnd::Done } else { ChunkEnd::Continue }
}

/// Longest wait for a controller's command (validation caps `timeout_s` below).
const MAX_WAIT: Duration = Duration::from_secs(24 * 3600);

/// A waiting session's deadline passed: holds the command in force (`on_timeout: hold`;
/// recorded as a command would be) or says why the session fails.
fn on_deadline(
    pool: &LocalPool,
    session: &Session,
    inner: &mut crate::engine::session::Inner,
    due: Awaiting,
) -> Result<(), String> {
    let crate::engine::session::Inner { world: Some(world), control: Some(c), .. } = inner else {
        return Err("internal error: a waiting session lost its world".into());
    };
    let timeout_s = world.external().map_or(0.0, |e| e.timeout_s);
    if !c.ever_attached {
        let attach_s = world.external().map_or(0.0, |e| e.attach_timeout_s);
        return Err(format!("no controller attached within {attach_s} s"));
    }
    if !world.hold_command() {
        return Err(format!(
            "external controller: no command for step {} within {timeout_s} s",
            due.step
        ));
    }
    let mut batch = Vec::new();
    record_taken(world, &mut c.chunk.step_events, &mut batch);
    c.awaiting = None;
    if let Some(port) = &session.control {
        port.next_wait();
    }
    let n_frames = batch.iter().filter(|p| matches!(p, Pending::Frame(_))).count();
    pool.registry.metrics.frames_recorded.fetch_add(n_frames as u64, Ordering::Relaxed);
    if let Some(log) = session.log() {
        log.append(batch);
    }
    Ok(())
}

/// The text of a panic payload.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic".to_string()
    }
}

/// The first recorded step after `step`.
fn next_record_step(step: u64, record_every: u64, n_steps: u64) -> u64 {
    ((step / record_every + 1) * record_every).min(n_steps)
}

/// Steps one chunk of `session` (or parks it, or ends it) and puts it where it goes next.
pub(super) fn step_session(pool: &LocalPool, session: Arc<Session>) {
    let (registry, scheduler) = (&pool.registry, &pool.scheduler);
    let durable = registry.durable.as_ref();
    let facts = &session.facts;
    let mut inner = session.lock();
    if inner.has_ended() {
        drop(inner);
        scheduler.release_slot(&session);
        return;
    }
    if session.cancel_requested.load(Ordering::Relaxed) {
        let summary = inner.world.as_ref().map(World::summary);
        let (status, reason) = (
            inner.cancel_status,
            inner.reason.take().unwrap_or_else(|| "cancelled by a client".into()),
        );
        session.finish_locked(
            &mut inner,
            EndInfo { status, reason: Some(reason), summary },
            durable,
        );
        drop(inner);
        scheduler.release_slot(&session);
        return;
    }
    if let Some(due) = inner.control.as_ref().and_then(|c| c.awaiting) {
        if Instant::now() < due.deadline {
            return; // Not due yet: the deadline's timer entry wakes it.
        }
        if let Err(reason) = on_deadline(pool, &session, &mut inner, due) {
            let summary = inner.world.as_ref().map(World::summary);
            let end = EndInfo { status: SessionStatus::Failed, reason: Some(reason), summary };
            session.finish_locked(&mut inner, end, durable);
            drop(inner);
            scheduler.release_slot(&session);
            registry.enforce_retention();
            return;
        }
    }
    if inner.paused {
        inner.parked = true;
        return;
    }
    let Some(mut world) = inner.world.take() else {
        // Cannot happen (a live session off a worker has its world); end it rather than spin.
        let end = EndInfo {
            status: SessionStatus::Failed,
            reason: Some("internal error: session lost its world".into()),
            summary: None,
        };
        session.finish_locked(&mut inner, end, durable);
        drop(inner);
        scheduler.release_slot(&session);
        return;
    };
    let now = Instant::now();
    if inner.started.is_none() {
        let started = std::time::SystemTime::now();
        inner.started = Some((started, now));
        inner.status = SessionStatus::Running;
        if let Some(store) = registry.store() {
            if let Err(e) = store.mark_running(&session.id, crate::lifecycle::unix_s(started)) {
                // A store that cannot write says so once (its health); this is a detail.
                if e.is_unwritable() {
                    tracing::debug!(session = %session.id, "could not store the start: {e}");
                } else {
                    tracing::error!(session = %session.id, "could not store the start: {e}");
                }
            }
            inner.progress_written = Some(now);
        }
    }
    let step = world.frame().step;
    let dt = facts.dt_s;
    let chunk_steps = (registry.config.chunk_vehicle_steps / facts.n_vehicles.max(1) as u64).max(1);
    let mut target = step.saturating_add(chunk_steps);
    let mut pace = None;
    if let Some(rtf) = facts.realtime_factor {
        let t = world.frame().t_s;
        let anchor = *inner.pace_anchor.get_or_insert_with(|| {
            now.checked_sub(Duration::from_secs_f64(t / rtf)).unwrap_or(now)
        });
        let elapsed = now.saturating_duration_since(anchor).as_secs_f64();
        let allowed = (elapsed * rtf / dt + 1e-9).floor() as u64;
        target = target.min(allowed);
        pace = Some((anchor, rtf));
        if target <= step {
            inner.world = Some(world);
            drop(inner);
            let next = next_record_step(step, facts.record_every_steps, facts.n_steps);
            let due = anchor + Duration::from_secs_f64(next as f64 * dt / rtf);
            scheduler.timer.schedule(due.min(now + MAX_PACE_SLEEP), session);
            return;
        }
    }
    inner.on_worker = true;
    let mut ctl = inner.control.as_mut().map(|c| std::mem::take(&mut c.chunk));
    drop(inner);

    let mut batch = Vec::new();
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        let flags = (&session.cancel_requested, &session.operator_waiting);
        run_chunk(&mut world, target, flags, &mut batch, ctl.as_mut())
    }));
    let stepped = world.frame().step.saturating_sub(step);
    registry.metrics.steps.fetch_add(stepped, Ordering::Relaxed);
    registry.metrics.vehicle_steps.fetch_add(stepped * facts.n_vehicles as u64, Ordering::Relaxed);
    let n_frames = batch.iter().filter(|p| matches!(p, Pending::Frame(_))).count();
    registry.metrics.frames_recorded.fetch_add(n_frames as u64, Ordering::Relaxed);
    if let Some(log) = session.log() {
        log.append(batch);
    }
    session.progress_step.store(world.frame().step, Ordering::Relaxed);

    let mut inner = session.lock();
    inner.on_worker = false;
    if session.operator_waiting.load(Ordering::Relaxed) {
        crate::engine::take_waiting(&session, &mut inner, &mut world);
    }
    if let (Some(c), Some(ctl)) = (inner.control.as_mut(), ctl) {
        c.chunk = ctl;
    }
    let end = match outcome {
        Err(payload) => {
            let message = panic_message(payload.as_ref());
            tracing::error!(session = %session.id, "simulation panicked: {message}");
            Some((
                SessionStatus::Failed,
                Some(format!("internal error: the simulation panicked: {message}")),
                None,
            ))
        }
        Ok(ChunkEnd::Failed(e)) => {
            Some((SessionStatus::Failed, Some(e.to_string()), Some(world.summary())))
        }
        Ok(ChunkEnd::Done) => Some((SessionStatus::Completed, None, Some(world.summary()))),
        Ok(ChunkEnd::Cancelled) => Some((
            SessionStatus::Cancelled,
            Some("cancelled by a client".into()),
            Some(world.summary()),
        )),
        Ok(ChunkEnd::Continue | ChunkEnd::AwaitCommand)
            if session.cancel_requested.load(Ordering::Relaxed) =>
        {
            Some((
                SessionStatus::Cancelled,
                Some("cancelled by a client".into()),
                Some(world.summary()),
            ))
        }
        Ok(ChunkEnd::Continue | ChunkEnd::AwaitCommand) => None,
    };
    if let Some((status, reason, summary)) = end {
        // Back in the session for its end's record (the command log).
        inner.world = Some(world);
        // A cancel may carry its own status and reason (deletion, shutdown).
        let (status, reason) = match (status, inner.reason.take()) {
            (SessionStatus::Cancelled, Some(r)) => (inner.cancel_status, Some(r)),
            _ => (status, reason),
        };
        session.finish_locked(&mut inner, EndInfo { status, reason, summary }, durable);
        drop(inner);
        scheduler.release_slot(&session);
        registry.enforce_retention();
        return;
    }
    if let Some(store) = registry.store()
        && inner.progress_written.is_none_or(|t| t.elapsed() >= registry.config.progress_every)
    {
        inner.progress_written = Some(Instant::now());
        if let Err(e) = store.record_progress(&session.id, world.frame().step) {
            if e.is_unwritable() {
                tracing::debug!(session = %session.id, "could not store the progress: {e}");
            } else {
                tracing::warn!(session = %session.id, "could not store the progress: {e}");
            }
        }
    }
    let step = world.frame().step;
    let awaiting = world.awaiting_command();
    // Before a controller has attached, the wait is for the attach.
    let attached = inner.control.as_ref().is_some_and(|c| c.ever_attached);
    let timeout_s =
        world.external().map_or(0.0, |e| if attached { e.timeout_s } else { e.attach_timeout_s });
    inner.world = Some(world);
    if awaiting {
        // Waits for its controller, on no worker: in the timer until its deadline.
        let timeout = Duration::try_from_secs_f64(timeout_s).unwrap_or(MAX_WAIT);
        let deadline = Instant::now() + timeout.min(MAX_WAIT);
        if let Some(c) = inner.control.as_mut() {
            c.awaiting = Some(Awaiting { step, deadline });
        }
        drop(inner);
        if let Some(port) = &session.control {
            let wait = port.next_wait();
            port.notify();
            scheduler.timer.schedule_deadline(deadline, session, wait);
        }
        return;
    }
    if inner.paused {
        inner.parked = true;
        return;
    }
    drop(inner);
    match pace {
        None => scheduler.make_ready(session),
        Some((anchor, rtf)) => {
            let now = Instant::now();
            let next = next_record_step(step, facts.record_every_steps, facts.n_steps);
            let due = anchor + Duration::from_secs_f64(next as f64 * dt / rtf);
            if due <= now {
                scheduler.make_ready(session);
            } else {
                scheduler.timer.schedule(due.min(now + MAX_PACE_SLEEP), session);
            }
        }
    }
}
