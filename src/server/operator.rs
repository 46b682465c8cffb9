//! The operator, live: `POST /api/v1/sessions/{id}/commands` (and the same objects over the
//! stream socket, `ws.rs`) gives a running session a command (`sim::world::operator`);
//! `GET /api/v1/sessions/{id}/operator-commands` lists those it took. Under team access only
//! the session's owner (or an admin) may command it, as for every control request.

use super::AppState;
use super::auth::Caller;
use super::error::ApiError;
use super::extract::{Body, SessionId};
use crate::engine::{Engine, OperateError, Session};
use crate::sim::scenario::ScenarioError;
use crate::sim::world::parse_operator;
use crate::wire::{FieldProblem, OperatorAccepted, Problem};
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use std::sync::Arc;

/// The error of a refused command, for session `id`.
fn refused(e: OperateError, id: &str) -> ApiError {
    match e {
        OperateError::NotFound => ApiError::NotFound(format!("no session `{id}`")),
        OperateError::Ended => ApiError::Conflict(format!("session `{id}` has already ended")),
        OperateError::Invalid(e) => ApiError::InvalidCommand(e),
        OperateError::Busy(why) => ApiError::Unavailable(format!("{why}; try again")),
        OperateError::StoreFull => ApiError::store_full(),
        OperateError::Storage => ApiError::store_unavailable(),
    }
}

/// Parses and gives `session` the command in `body` (blocking: call it off the async threads).
pub(super) fn operate(
    engine: &Engine,
    session: &Arc<Session>,
    body: &[u8],
) -> Result<OperatorAccepted, ApiError> {
    let text = std::str::from_utf8(body).map_err(|_| {
        ApiError::InvalidCommand(ScenarioError::single("(root)", "the body is not UTF-8"))
    })?;
    let (command, at_s) = parse_operator(text).map_err(ApiError::InvalidCommand)?;
    let record =
        engine.operate(session, command, at_s).map_err(|e| refused(e, &session.id.to_string()))?;
    Ok(OperatorAccepted::new(&record, session.facts.dt_s))
}

/// The problems of a refused command, as the stream's `error` reply carries them.
pub(super) fn problems(e: &ApiError) -> Option<Vec<FieldProblem>> {
    e.problem().errors
}

/// Give a live session under formation control an operator's command.
#[utoipa::path(post, path = "/api/v1/sessions/{id}/commands", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    request_body(content = Object, content_type = "application/json",
        description = "One command, with an optional `at_s` [s] (absent: the next step): \
            `{\"type\": \"recall\", \"vehicle\": 2}`, \
            `{\"type\": \"set_node\", \"vehicle\": 1, \"offset_m\": [0, 10, 0]}`, \
            `{\"type\": \"append_motion\", \"speed_mps\": 1.5, \"pitch_deg\": 0, \"yaw_deg\": 90, \"yaw_rate_dps\": 0}`, \
            `{\"type\": \"add_obstacle\", \"obstacle\": {\"sphere\": {\"center_m\": [200, 0, 10], \"radius_m\": 5}}}`, \
            `{\"type\": \"remove_obstacle\", \"obstacle\": 3}`. See api/README.md."),
    responses(
        (status = 202, description = "Taken: applied at `step`, kept with the run", body = OperatorAccepted),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The session has ended", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "The command does not apply (`errors` name the fields)", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The session store cannot write now, or the session's worker did not take the command in time", body = Problem, content_type = "application/problem+json"),
        (status = 507, description = "The session store's disk is full", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn post_command(
    State(state): State<AppState>,
    caller: Caller,
    SessionId(id): SessionId,
    Body(body): Body,
) -> Result<Response, ApiError> {
    let session = super::sessions::find(&state, &caller, &id).await?;
    let engine = state.engine.clone();
    let accepted = super::blocking(move || operate(&engine, &session, &body)).await??;
    Ok((StatusCode::ACCEPTED, Json(accepted)).into_response())
}

/// The operator's commands a session took, in order of arrival.
#[utoipa::path(get, path = "/api/v1/sessions/{id}/operator-commands", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 200, description = "Every command taken, in order", body = [OperatorAccepted]),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn get_operator_commands(
    State(state): State<AppState>,
    caller: Caller,
    SessionId(id): SessionId,
) -> Result<Json<Vec<OperatorAccepted>>, ApiError> {
    let session: Arc<Session> = super::sessions::find(&state, &caller, &id).await?;
    let engine = state.engine.clone();
    let dt_s = session.facts.dt_s;
    let records = super::blocking(move || engine.operator_commands(&session))
        .await?
        .map_err(|e| ApiError::Internal(format!("loading the operator commands: {e}")))?;
    Ok(Json(records.iter().map(|r| OperatorAccepted::new(r, dt_s)).collect()))
}
