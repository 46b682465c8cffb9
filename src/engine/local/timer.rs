//! The timer: a heap of wake-up times served by one thread, which puts paced sessions back in
//! the ready FIFO when their next frame is due. A paced session waits here, never on a worker.

use super::scheduler::Scheduler;
use crate::engine::session::Session;
use std::cmp::Ordering as CmpOrdering;
use std::collections::BinaryHeap;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Instant;

/// A session asleep until `due`.
struct TimerEntry {
    due: Instant,
    n: u64,
    session: Arc<Session>,
    /// A controller's deadline: the wait it ends (stale once the session's wait moved on).
    wait: Option<u64>,
}

impl TimerEntry {
    /// Whether the entry still means something (a deadline of a wait that ended does not).
    fn is_live(&self) -> bool {
        let port = self.session.control.as_ref();
        self.wait.is_none_or(|w| port.is_some_and(|p| p.wait_seq.load(Ordering::Relaxed) == w))
    }
}

impl PartialEq for TimerEntry {
    fn eq(&self, other: &Self) -> bool {
        (self.due, self.n) == (other.due, other.n)
    }
}
impl Eq for TimerEntry {}
impl PartialOrd for TimerEntry {
    fn partial_cmp(&self, other: &Self) -> Option<CmpOrdering> {
        Some(self.cmp(other))
    }
}
impl Ord for TimerEntry {
    /// Reversed, so that the max-heap pops the earliest entry.
    fn cmp(&self, other: &Self) -> CmpOrdering {
        (other.due, other.n).cmp(&(self.due, self.n))
    }
}

#[derive(Default)]
struct TimerInner {
    heap: BinaryHeap<TimerEntry>,
    n: u64,
    shutdown: bool,
}

/// A timer wheel's poor cousin: a heap of wake-up times served by one thread.
#[derive(Default)]
pub(crate) struct Timer {
    inner: Mutex<TimerInner>,
    cv: Condvar,
}

impl Timer {
    fn lock(&self) -> std::sync::MutexGuard<'_, TimerInner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn schedule(&self, due: Instant, session: Arc<Session>) {
        self.schedule_entry(due, session, None);
    }

    /// Wakes a session waiting for its controller at its deadline, unless wait `wait` has
    /// ended by then.
    pub fn schedule_deadline(&self, due: Instant, session: Arc<Session>, wait: u64) {
        self.schedule_entry(due, session, Some(wait));
    }

    fn schedule_entry(&self, due: Instant, session: Arc<Session>, wait: Option<u64>) {
        let mut inner = self.lock();
        inner.n += 1;
        let n = inner.n;
        let earliest = inner.heap.peek().is_none_or(|top| due < top.due);
        inner.heap.push(TimerEntry { due, n, session, wait });
        if earliest {
            self.cv.notify_one();
        }
    }

    pub fn shutdown(&self) {
        self.lock().shutdown = true;
        self.cv.notify_all();
    }

    /// Number of sessions asleep.
    pub fn len(&self) -> usize {
        self.lock().heap.len()
    }

    /// The timer thread: moves due sessions to the ready FIFO.
    pub fn run(&self, scheduler: &Scheduler) {
        let mut inner = self.lock();
        loop {
            if inner.shutdown {
                return;
            }
            let now = Instant::now();
            let mut due = Vec::new();
            while inner.heap.peek().is_some_and(|top| top.due <= now) {
                if let Some(e) = inner.heap.pop().filter(TimerEntry::is_live) {
                    due.push(e.session);
                }
            }
            if !due.is_empty() {
                drop(inner);
                let mut sched = scheduler.lock();
                for s in due {
                    sched.ready.push_back(s);
                }
                scheduler.ready_cv.notify_all();
                drop(sched);
                inner = self.lock();
                continue;
            }
            inner = match inner.heap.peek().map(|top| top.due) {
                Some(due) => {
                    let wait = due.saturating_duration_since(now);
                    self.cv.wait_timeout(inner, wait).unwrap_or_else(|e| e.into_inner()).0
                }
                None => self.cv.wait(inner).unwrap_or_else(|e| e.into_inner()),
            };
        }
    }
}
