//! Where live sessions are found: the in-memory registry of the sessions this process knows
//! (durable storage is `crate::store`, written through by the engine).

use super::session::Session;
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, RwLock};
use uuid::Uuid;

/// Storage of the session registry. Implementations must be cheap to call from async code
/// (no blocking I/O under these calls; a persistent store buffers its writes).
pub(crate) trait SessionStore: Send + Sync {
    /// Adds a session; returns the one it replaces (same id: a re-run).
    fn insert(&self, session: Arc<Session>) -> Option<Arc<Session>>;
    /// The session with this id.
    fn get(&self, id: &Uuid) -> Option<Arc<Session>>;
    /// Removes and returns the session with this id.
    fn remove(&self, id: &Uuid) -> Option<Arc<Session>>;
    /// Every session, oldest first.
    fn list(&self) -> Vec<Arc<Session>>;
    /// Number of sessions held.
    fn len(&self) -> usize;
}

/// The in-memory store: a map by id and an index by creation order.
#[derive(Default)]
pub(crate) struct MemoryStore {
    inner: RwLock<MemoryInner>,
}

#[derive(Default)]
struct MemoryInner {
    by_id: HashMap<Uuid, Arc<Session>>,
    by_seq: BTreeMap<u64, Uuid>,
}

impl SessionStore for MemoryStore {
    fn insert(&self, session: Arc<Session>) -> Option<Arc<Session>> {
        let mut inner = super::write(&self.inner);
        inner.by_seq.insert(session.seq, session.id);
        inner.by_id.insert(session.id, session)
    }

    fn get(&self, id: &Uuid) -> Option<Arc<Session>> {
        super::read(&self.inner).by_id.get(id).cloned()
    }

    fn remove(&self, id: &Uuid) -> Option<Arc<Session>> {
        let mut inner = super::write(&self.inner);
        let session = inner.by_id.remove(id)?;
        inner.by_seq.remove(&session.seq);
        Some(session)
    }

    fn list(&self) -> Vec<Arc<Session>> {
        let inner = super::read(&self.inner);
        inner.by_seq.values().filter_map(|id| inner.by_id.get(id).cloned()).collect()
    }

    fn len(&self) -> usize {
        super::read(&self.inner).by_id.len()
    }
}
