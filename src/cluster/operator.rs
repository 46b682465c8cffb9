//! Operator commands in cluster mode: a client sends its command to any API node; the session
//! runs on a worker, which takes it into the world it steps and writes it to the shared store
//! before answering (the API node is a pipe). A worker that pulls a session — the first time,
//! after another worker was lost, or for a rerun — replays every command the store keeps for
//! it, so the run is the one the commands made.
//!
//! Request `shoal.operator.<session>` (body `OperatorRequest`), answered by the worker
//! running the session with `OperatorAnswer`. No responder: no worker holds the session yet
//! (it is queued, or moving to another worker); the API node asks again every
//! `RETRY_EVERY` for up to `NO_WORKER_WAIT`, then refuses the command as busy.

use crate::engine::{FrameLog, OperateError, Session, operate_on};
use crate::sim::control::Control;
use crate::sim::scenario::{FieldError, Scenario, ScenarioError};
use crate::sim::world::{OperatorCommand, OperatorRecord};
use crate::store::{PgStore, RunStore, records};
use async_nats::Client;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Duration;
use uuid::Uuid;

/// How often an API node with no worker holding the session asks again.
const RETRY_EVERY: Duration = Duration::from_millis(200);
/// How long an API node looks for the worker running a session.
const NO_WORKER_WAIT: Duration = Duration::from_secs(5);
/// How long one request waits for the worker's answer (it takes the command at its next step,
/// and writes it to the store).
const ANSWER_WAIT: Duration = Duration::from_secs(10);

/// Subject of operator requests for `session`.
pub fn operator_subject(session: &Uuid) -> String {
    format!("shoal.operator.{session}")
}

/// A command relayed to the worker.
#[derive(Debug, Serialize, Deserialize)]
struct OperatorRequest {
    /// The command in its contract form.
    command: OperatorCommand,
    at_s: Option<f64>,
}

/// The worker's answer.
#[derive(Debug, Serialize, Deserialize)]
#[serde(untagged)]
enum OperatorAnswer {
    /// Taken: the record as the store keeps it ([`records::operator_record_json`]).
    Taken { taken: String },
    Refused {
        refused: Refusal,
        message: String,
        #[serde(default)]
        errors: Vec<(String, String)>,
    },
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum Refusal {
    Ended,
    Invalid,
    Busy,
    StoreFull,
    Storage,
}

impl From<OperateError> for OperatorAnswer {
    fn from(e: OperateError) -> Self {
        let message = e.to_string();
        let (refused, errors) = match e {
            OperateError::NotFound | OperateError::Ended => (Refusal::Ended, Vec::new()),
            OperateError::Invalid(e) => {
                (Refusal::Invalid, e.errors.into_iter().map(|f| (f.path, f.message)).collect())
            }
            OperateError::Busy(_) => (Refusal::Busy, Vec::new()),
            OperateError::StoreFull => (Refusal::StoreFull, Vec::new()),
            OperateError::Storage => (Refusal::Storage, Vec::new()),
        };
        Self::Refused { refused, message, errors }
    }
}

impl OperatorAnswer {
    fn into_result(self) -> Result<OperatorRecord, OperateError> {
        match self {
            Self::Taken { taken } => records::operator_record_from_json(&taken)
                .map_err(|e| OperateError::Busy(format!("the worker's answer: {e}"))),
            Self::Refused { refused, message, errors } => Err(match refused {
                Refusal::Ended => OperateError::Ended,
                Refusal::Invalid => OperateError::Invalid(ScenarioError {
                    errors: errors.into_iter().map(|(p, m)| FieldError::new(p, m)).collect(),
                }),
                Refusal::Busy => OperateError::Busy(message),
                Refusal::StoreFull => OperateError::StoreFull,
                Refusal::Storage => OperateError::Storage,
            }),
        }
    }
}

/// The API node's side: asks the worker running `session` to take the command.
pub(crate) async fn relay(
    client: &Client,
    session: &Session,
    command: &OperatorCommand,
    at_s: Option<f64>,
) -> Result<OperatorRecord, OperateError> {
    let body = serde_json::to_vec(&OperatorRequest { command: command.clone(), at_s })
        .map_err(|e| OperateError::Busy(e.to_string()))?;
    let deadline = tokio::time::Instant::now() + NO_WORKER_WAIT;
    loop {
        let asked = client.request(operator_subject(&session.id), body.clone().into());
        match tokio::time::timeout(ANSWER_WAIT, asked).await {
            Err(_) => return Err(OperateError::Busy("the worker did not answer".into())),
            Ok(Err(e)) if e.kind() == async_nats::client::RequestErrorKind::NoResponders => {
                if session.lock().has_ended() {
                    return Err(OperateError::Ended);
                }
                if tokio::time::Instant::now() >= deadline {
                    return Err(OperateError::Busy(
                        "no worker runs this session yet (it is queued)".into(),
                    ));
                }
                tokio::time::sleep(RETRY_EVERY).await;
            }
            Ok(Err(e)) => return Err(OperateError::Busy(format!("the broker: {e}"))),
            Ok(Ok(m)) => {
                return serde_json::from_slice::<OperatorAnswer>(&m.payload)
                    .map_err(|e| OperateError::Busy(format!("the worker's answer: {e}")))?
                    .into_result();
            }
        }
    }
}

/// The worker's side: takes the commands for `session` (which it runs) until its log ends.
/// Only for a session that takes commands (`takes_commands`).
pub(crate) fn serve(
    client: Client,
    store: Arc<PgStore>,
    session: &Arc<Session>,
    log: &Arc<FrameLog>,
) {
    if !takes_commands(&session.scenario) {
        return;
    }
    let (session, log) = (session.clone(), log.clone());
    tokio::spawn(async move {
        let subject = operator_subject(&session.id);
        super::answer_while_live(&client, subject, &log, "operator commands", |payload| {
            let (store, session) = (store.clone(), session.clone());
            async move {
                let answer = match serde_json::from_slice::<OperatorRequest>(&payload) {
                    Err(e) => OperatorAnswer::Refused {
                        refused: Refusal::Invalid,
                        message: format!("a malformed operator request: {e}"),
                        errors: vec![("(root)".into(), e.to_string())],
                    },
                    Ok(OperatorRequest { command, at_s }) => {
                        let (store, s) = (store.clone(), session.clone());
                        let taken = tokio::task::spawn_blocking(move || {
                            let store: Arc<dyn RunStore> = store;
                            operate_on(Some(store), &s, command, at_s)
                        })
                        .await;
                        match taken {
                            Ok(Ok(record)) => OperatorAnswer::Taken {
                                taken: records::operator_record_json(&record),
                            },
                            Ok(Err(e)) => e.into(),
                            Err(e) => OperateError::Busy(format!("the worker: {e}")).into(),
                        }
                    }
                };
                serde_json::to_vec(&answer).unwrap_or_default()
            }
        })
        .await;
    });
}

/// Whether a session of `scenario` takes operator commands: one with a structure, under
/// formation control or under outside control (whose observer holds the structure).
fn takes_commands(scenario: &Scenario) -> bool {
    scenario.structure.is_some() && !matches!(scenario.control, Control::OpenLoop(_))
}

/// The commands the store keeps for session `id` (of `scenario`), for the worker that pulled it
/// to replay.
pub(crate) async fn stored_for(
    store: &Arc<PgStore>,
    id: Uuid,
    scenario: &Scenario,
) -> Result<Vec<OperatorRecord>, super::BrokerError> {
    if !takes_commands(scenario) {
        return Ok(Vec::new());
    }
    let store = store.clone();
    let bodies = super::blocking(move || store.load_operator_commands(&id)).await??;
    Ok(bodies.iter().map(|b| records::operator_record_from_json(b)).collect::<Result<_, _>>()?)
}
