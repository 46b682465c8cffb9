//! The bodies of cluster messages. Work and control bodies are small JSON objects; a run's
//! batch is binary: the frames as the store encodes them (`store::codec`, compressed), then
//! the events as JSON — `u32` (little-endian) length of the frames blob, the blob, the events.
//! Summaries and events travel as the store's versioned records (`store::records`), never as
//! the core's types.

use crate::engine::{Entry, Pending};
use crate::lifecycle::SessionStatus;
use crate::sim::world::{Event, Frame, Summary};
use crate::store::records::{self, SummaryRecord};
use serde::{Deserialize, Serialize};
use uuid::Uuid;

/// Largest decompressed frames blob accepted [bytes] (a batch holds at most
/// [`MAX_BATCH_FRAMES`] frames of at most a few hundred vehicles).
const MAX_RAW_BATCH_BYTES: usize = 256 << 20;

/// Most frames in one batch message (well under NATS's default 1 MiB payload once compressed).
pub const MAX_BATCH_FRAMES: usize = 200;

/// A session to run.
#[derive(Debug, Serialize, Deserialize)]
pub struct SessionWork {
    /// Session id (its document is in the store).
    pub id: Uuid,
    /// A rerun under external control that replays the command log the store keeps for it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub replay: bool,
}

/// A sweep variant to run.
#[derive(Debug, Serialize, Deserialize)]
pub struct VariantWork {
    /// Sweep id (its document is in the store).
    pub sweep: Uuid,
    /// Variant number.
    pub k: u64,
    /// The submitter's caps: steps per run.
    pub max_steps: u64,
    /// The submitter's caps: vehicles per run.
    pub max_vehicles: usize,
}

/// A request on a session or a sweep.
#[derive(Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(tag = "op", rename_all = "lowercase")]
pub enum ControlMessage {
    /// End it.
    Cancel {
        /// The end's reason.
        reason: String,
    },
    /// Stop stepping.
    Pause,
    /// Step again.
    Resume,
}

/// A worker began a run.
#[derive(Debug, Serialize, Deserialize)]
pub struct RunStart {
    /// Start [s since the Unix epoch].
    pub started_unix_s: f64,
}

/// A run ended (and is stored).
#[derive(Debug, Serialize, Deserialize)]
pub struct RunEndMessage {
    /// Final status (its name: `completed`, `failed`, ...).
    #[serde(with = "status_name")]
    pub status: SessionStatus,
    /// Why, when it did not complete.
    pub reason: Option<String>,
    /// The summary.
    pub summary: Option<SummaryRecord>,
}

/// A session status as its name ([`SessionStatus::as_str`]).
mod status_name {
    use crate::lifecycle::SessionStatus;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(status: &SessionStatus, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(status.as_str())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<SessionStatus, D::Error> {
        let name = String::deserialize(d)?;
        SessionStatus::parse(&name)
            .ok_or_else(|| serde::de::Error::custom(format!("unknown status `{name}`")))
    }
}

impl RunEndMessage {
    /// The end of a run with `status`.
    pub fn new(status: SessionStatus, reason: Option<String>, summary: Option<&Summary>) -> Self {
        Self { status, reason, summary: summary.map(SummaryRecord::from) }
    }

    /// The summary, if this build reads its record's version.
    pub fn summary(self) -> Result<Option<Summary>, String> {
        self.summary.map(SummaryRecord::into_summary).transpose().map_err(|e| e.to_string())
    }
}

/// Encodes log entries (complete steps, in log order) as one batch body.
pub fn encode_batch(entries: &[Entry]) -> Vec<u8> {
    let frames: Vec<&Frame> = entries
        .iter()
        .filter_map(|e| match e {
            Entry::Frame { frame, .. } => Some(frame.as_ref()),
            Entry::Event(_) => None,
        })
        .collect();
    let events: Vec<&Event> = entries
        .iter()
        .filter_map(|e| match e {
            Entry::Event(ev) => Some(ev.as_ref()),
            Entry::Frame { .. } => None,
        })
        .collect();
    let blob = crate::store::codec::encode(&frames);
    let json = records::events_json(events).into_bytes();
    let mut out = Vec::with_capacity(4 + blob.len() + json.len());
    out.extend_from_slice(&(blob.len() as u32).to_le_bytes());
    out.extend_from_slice(&blob);
    out.extend_from_slice(&json);
    out
}

/// Decodes a batch body into entries in log order (each frame, then the events of its step),
/// keeping only steps after `after` (every step with `None`: nothing applied yet).
pub(crate) fn decode_batch(body: &[u8], after: Option<u64>) -> Result<Vec<Pending>, String> {
    let len = body.get(..4).ok_or("batch shorter than its header")?;
    let len = u32::from_le_bytes([len[0], len[1], len[2], len[3]]) as usize;
    let blob = body.get(4..4 + len).ok_or("batch shorter than its frames")?;
    let frames =
        crate::store::codec::decode(blob, MAX_RAW_BATCH_BYTES).map_err(|e| e.to_string())?;
    let events = std::str::from_utf8(&body[4 + len..]).map_err(|e| format!("batch events: {e}"))?;
    let events = records::events_from_json(events).map_err(|e| format!("batch events: {e}"))?;
    let mut out = Vec::with_capacity(frames.len() + events.len());
    let new = |step: u64| after.is_none_or(|a| step > a);
    let mut events = events.into_iter().filter(|e| new(e.step)).peekable();
    for frame in frames.into_iter().filter(|f| new(f.step)) {
        while let Some(e) = events.next_if(|e| e.step < frame.step) {
            out.push(Pending::Event(e));
        }
        out.push(Pending::Frame(frame));
    }
    out.extend(events.map(Pending::Event));
    Ok(out)
}

/// The last step among entries.
pub fn last_step(entries: &[Entry]) -> Option<u64> {
    entries.last().map(|e| match e {
        Entry::Frame { frame, .. } => frame.step,
        Entry::Event(ev) => ev.step,
    })
}

/// Splits log entries into batches of at most [`MAX_BATCH_FRAMES`] frames, cutting only
/// before a frame (so every batch ends with complete steps).
pub fn split_batches(entries: &[Entry]) -> Vec<&[Entry]> {
    let mut out = Vec::new();
    let (mut start, mut frames) = (0, 0);
    for (i, e) in entries.iter().enumerate() {
        if matches!(e, Entry::Frame { .. }) {
            if frames == MAX_BATCH_FRAMES {
                out.push(&entries[start..i]);
                start = i;
                frames = 0;
            }
            frames += 1;
        }
    }
    if start < entries.len() {
        out.push(&entries[start..]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::{Limits, preset};
    use crate::sim::world::World;
    use std::sync::Arc;

    fn entries() -> Vec<Entry> {
        let scenario = preset("paper-fig1").expect("preset");
        let mut world = World::new(&scenario, &Limits::default()).expect("world");
        let mut out = vec![Entry::Frame { index: 0, frame: Arc::new(world.frame().clone()) }];
        let mut index = 1;
        for _ in 0..3000 {
            world.step().expect("step");
            if world.is_record_step() {
                out.push(Entry::Frame { index, frame: Arc::new(world.frame().clone()) });
                index += 1;
            }
            out.extend(world.events().iter().cloned().map(|e| Entry::Event(Arc::new(e))));
        }
        out
    }

    fn step_of(p: &Pending) -> (u64, bool) {
        match p {
            Pending::Frame(f) => (f.step, true),
            Pending::Event(e) => (e.step, false),
        }
    }

    #[test]
    fn batches_round_trip_in_log_order_and_skip_applied_steps() {
        let entries = entries();
        assert!(entries.iter().any(|e| matches!(e, Entry::Event(_))), "the run raises events");
        let batches = split_batches(&entries);
        assert!(batches.len() > 1);
        assert_eq!(batches.iter().map(|b| b.len()).sum::<usize>(), entries.len());
        let mut decoded = Vec::new();
        for b in &batches {
            assert!(
                b.iter().filter(|e| matches!(e, Entry::Frame { .. })).count() <= MAX_BATCH_FRAMES
            );
            decoded.extend(decode_batch(&encode_batch(b), Some(0)).expect("decodes"));
        }
        // Everything after step 0, in the same order, bit for bit.
        let want: Vec<&Entry> = entries
            .iter()
            .filter(|e| match e {
                Entry::Frame { frame, .. } => frame.step > 0,
                Entry::Event(ev) => ev.step > 0,
            })
            .collect();
        assert_eq!(decoded.len(), want.len());
        for (d, w) in decoded.iter().zip(want) {
            match (d, w) {
                (Pending::Frame(a), Entry::Frame { frame, .. }) => assert_eq!(a, frame.as_ref()),
                (Pending::Event(a), Entry::Event(b)) => assert_eq!(a, b.as_ref()),
                _ => panic!("order differs at step {:?}", step_of(d)),
            }
        }
        // A batch replayed after its steps were applied adds nothing.
        let last = last_step(batches[0]).expect("steps");
        let again = decode_batch(&encode_batch(batches[0]), Some(last)).expect("decodes");
        assert!(again.is_empty());
    }
}
