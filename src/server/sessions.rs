//! The session routes: submit, list, one session, its scenario, cancel, rerun, pause, resume,
//! delete. Each is thin: extract, check the caller's limits (`admission`), call the engine (a
//! call that can write the store in `blocking`), answer with a `wire` type or an `ApiError`.
//! The trajectory download is `trajectory`'s, the stream `ws`'s.

use super::admission::{
    check_scenario_limits, check_session_limits, check_share_fits, memory_share, submit,
};
use super::auth::Caller;
use super::error::ApiError;
use super::extract::{ApiQuery, Body, SessionId};
use super::scenarios::{ScenarioDocument, parse_body};
use super::{AppState, blocking, created};
use crate::engine::Session;
use crate::wire::{Detail, Problem, SessionInfo, SessionPage};
use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use std::sync::Arc;
use utoipa::IntoParams;

/// The REST view of a session now.
fn info(session: &Session, detail: Detail) -> SessionInfo {
    SessionInfo::from_view(&session.view(), detail)
}

/// Submit a scenario: a new session, queued at once.
#[utoipa::path(post, path = "/api/v1/sessions", tag = "sessions",
    request_body(content = ScenarioDocument, content_type = "application/json",
        description = "A scenario document; its `realtime_factor` paces the session."),
    responses(
        (status = 201, description = "Admitted; `Location` names the session.", body = SessionInfo,
            headers(("location" = String, description = "The session's URL"))),
        (status = 400, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid scenario; `errors` lists each problem with its JSON path",
            body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "Queue full, or the memory budget or the caller's share of it spent (`too-many-requests`, see `Retry-After`); a per-user limit (`quota-exceeded`)",
            body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Shutting down, or the session store cannot write now",
            body = Problem, content_type = "application/problem+json"),
        (status = 507, description = "The session store's disk is full: nothing new is accepted until space is freed",
            body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn create_session(
    State(state): State<AppState>,
    caller: Caller,
    Body(body): Body,
) -> Result<Response, ApiError> {
    let engine = state.engine.clone();
    let session = blocking(move || -> Result<Arc<Session>, ApiError> {
        let scenario = parse_body(&body)?;
        check_scenario_limits(&caller, &scenario)?;
        // parse_body checked the body is UTF-8.
        let document: Arc<str> = String::from_utf8_lossy(&body).into();
        let gate = state.auth.as_ref().and_then(|a| a.gate(&caller));
        let _counting = gate.as_ref().map(|g| g.lock());
        check_session_limits(&engine, &caller)?;
        submit(&engine, &caller, scenario, document)
    })
    .await??;
    let info = info(&session, Detail::Brief);
    let location = info.links.self_.clone();
    created(&location, info)
}

/// Paging and filter of the session list.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ListParams {
    /// Only sessions with this status.
    pub status: Option<crate::wire::SessionStatus>,
    /// Page size (default 50, at most 1000).
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<usize>,
    /// Sessions to skip (default 0, at most 10⁹).
    #[param(minimum = 0, maximum = 1_000_000_000)]
    pub offset: Option<usize>,
}

/// Largest `offset` of the session list (as documented in the OpenAPI document).
const MAX_OFFSET: usize = 1_000_000_000;

/// List sessions, oldest first, a page at a time.
#[utoipa::path(get, path = "/api/v1/sessions", tag = "sessions", params(ListParams),
    responses(
        (status = 200, description = "A page of sessions", body = SessionPage),
        (status = 400, description = "Bad query", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn list_sessions(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(q): ApiQuery<ListParams>,
) -> Result<Json<SessionPage>, ApiError> {
    let limit = q.limit.unwrap_or(50);
    if limit == 0 || limit > 1000 {
        return Err(ApiError::BadRequest(format!("limit must be in 1..=1000, got {limit}")));
    }
    let offset = q.offset.unwrap_or(0);
    // The documented bound (serde alone refuses only offsets beyond usize::MAX).
    if offset > MAX_OFFSET {
        return Err(ApiError::BadRequest(format!(
            "offset must be at most {MAX_OFFSET}, got {offset}"
        )));
    }
    let all: Vec<_> = state
        .engine
        .list()
        .into_iter()
        .filter(|s| caller.may_access(s.owner.as_deref()))
        .filter(|s| q.status.is_none_or(|st| s.status() == st.into()))
        .collect();
    let total = all.len();
    let sessions: Vec<SessionInfo> =
        all.iter().skip(offset).take(limit).map(|s| info(s, Detail::Brief)).collect();
    let next_offset =
        (offset.saturating_add(sessions.len()) < total).then(|| offset + sessions.len());
    Ok(Json(SessionPage { sessions, total, offset, limit, next_offset }))
}

/// The session `id` if the caller may see it; another user's is "not found", like one that
/// does not exist. On a cluster's API node a session admitted by another node is looked up in
/// the shared store (and followed from then on).
pub(super) async fn find(
    state: &AppState,
    caller: &Caller,
    id: &uuid::Uuid,
) -> Result<Arc<Session>, ApiError> {
    let session = match state.engine.get(id) {
        Some(s) => Some(s),
        None => {
            let (engine, id) = (state.engine.clone(), *id);
            blocking(move || engine.find(&id))
                .await?
                .map_err(|e| ApiError::Internal(format!("looking the session up: {e}")))?
        }
    };
    session
        .filter(|s| caller.may_access(s.owner.as_deref()))
        .ok_or_else(|| ApiError::NotFound(format!("no session `{id}`")))
}

/// A session: status, progress, timings, and the summary once it has ended.
#[utoipa::path(get, path = "/api/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 200, description = "The session", body = SessionInfo),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn get_session(
    State(state): State<AppState>,
    caller: Caller,
    SessionId(id): SessionId,
) -> Result<Json<SessionInfo>, ApiError> {
    let session = find(&state, &caller, &id).await?;
    Ok(Json(info(&session, Detail::Full)))
}

/// The scenario document of a session, exactly as it was submitted.
#[utoipa::path(get, path = "/api/v1/sessions/{id}/scenario", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 200, description = "The scenario document as submitted", body = ScenarioDocument),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn get_session_scenario(
    State(state): State<AppState>,
    caller: Caller,
    SessionId(id): SessionId,
) -> Result<Response, ApiError> {
    let session = find(&state, &caller, &id).await?;
    let document = bytes::Bytes::from(session.document.as_bytes().to_vec());
    Ok(([(header::CONTENT_TYPE, "application/json")], document).into_response())
}

/// Cancel a session (no-op if it has ended); its streams end with `end`/`cancelled`.
#[utoipa::path(post, path = "/api/v1/sessions/{id}/cancel", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 200, description = "The session after the cancel", body = SessionInfo),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn cancel_session(
    State(state): State<AppState>,
    caller: Caller,
    SessionId(id): SessionId,
) -> Result<Json<SessionInfo>, ApiError> {
    find(&state, &caller, &id).await?;
    let engine = state.engine.clone();
    let session = blocking(move || engine.cancel(&id, "cancelled by a client"))
        .await?
        .map_err(|e| ApiError::control(e, &id.to_string()))?;
    Ok(Json(info(&session, Detail::Full)))
}

/// The optional body of a rerun.
#[derive(Debug, Default, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RerunOptions {
    /// Under external control: replay the session's stored command log (default true; no
    /// controller needed), or wait for a new controller (false).
    #[serde(default)]
    pub replay: Option<bool>,
}

/// Run an ended session again from the start, under the same id (the same scenario gives the
/// same run: use it for a session `interrupted` by a server stop). A session under external
/// control replays its command log unless the body says `{"replay": false}`.
#[utoipa::path(post, path = "/api/v1/sessions/{id}/rerun", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    request_body(content = Option<RerunOptions>, content_type = "application/json",
        description = "Optional. `{\"replay\": false}`: an external-control session waits for a new controller instead of replaying its command log."),
    responses(
        (status = 400, description = "The body is not a rerun's options", body = Problem, content_type = "application/problem+json"),
        (status = 200, description = "The session, queued again", body = SessionInfo),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Not ended yet", body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "Queue full, or the memory budget or the caller's share of it spent (`too-many-requests`, see `Retry-After`); a per-user limit (`quota-exceeded`)",
            body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Shutting down, or the session store cannot write now",
            body = Problem, content_type = "application/problem+json"),
        (status = 507, description = "The session store's disk is full: nothing new is accepted until space is freed",
            body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn rerun_session(
    State(state): State<AppState>,
    caller: Caller,
    SessionId(id): SessionId,
    Body(body): Body,
) -> Result<Json<SessionInfo>, ApiError> {
    // No body, or `null` (the document allows it), is no options; anything else must be an
    // object (serde would also read a struct from an array).
    let options: RerunOptions = if body.iter().all(u8::is_ascii_whitespace) {
        RerunOptions::default()
    } else {
        let bad = |e: String| ApiError::BadRequest(format!("the rerun's options: {e}"));
        match serde_json::from_slice::<serde_json::Value>(&body).map_err(|e| bad(e.to_string()))? {
            serde_json::Value::Null => RerunOptions::default(),
            v @ serde_json::Value::Object(_) => {
                serde_json::from_value(v).map_err(|e| bad(e.to_string()))?
            }
            _ => return Err(bad("expected an object or null".into())),
        }
    };
    let replay = options.replay.unwrap_or(true);
    let old = find(&state, &caller, &id).await?;
    check_scenario_limits(&caller, &old.scenario)?;
    let share = memory_share(&state.engine, &caller);
    check_share_fits(&share, &old.scenario)?;
    let engine = state.engine.clone();
    let auth = state.auth.clone();
    let session = blocking(move || {
        let gate = auth.as_ref().and_then(|a| a.gate(&caller));
        let _counting = gate.as_ref().map(|g| g.lock());
        if old.status().is_final() {
            check_session_limits(&engine, &caller)?;
        }
        engine.rerun_replaying(&id, share, replay).map_err(|e| ApiError::rerun(e, &id.to_string()))
    })
    .await??;
    Ok(Json(info(&session, Detail::Brief)))
}

/// Pause a running or queued session (it keeps its place; resume continues it).
#[utoipa::path(post, path = "/api/v1/sessions/{id}/pause", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 200, description = "The session", body = SessionInfo),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Already ended", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn pause_session(
    State(state): State<AppState>,
    caller: Caller,
    SessionId(id): SessionId,
) -> Result<Json<SessionInfo>, ApiError> {
    find(&state, &caller, &id).await?;
    // Flags only (and, on a cluster, a message sent without waiting): no store call.
    let session = state.engine.pause(&id).map_err(|e| ApiError::control(e, &id.to_string()))?;
    Ok(Json(info(&session, Detail::Brief)))
}

/// Resume a paused session.
#[utoipa::path(post, path = "/api/v1/sessions/{id}/resume", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 200, description = "The session", body = SessionInfo),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Already ended", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn resume_session(
    State(state): State<AppState>,
    caller: Caller,
    SessionId(id): SessionId,
) -> Result<Json<SessionInfo>, ApiError> {
    find(&state, &caller, &id).await?;
    // Flags only (and, on a cluster, a message sent without waiting): no store call.
    let session = state.engine.resume(&id).map_err(|e| ApiError::control(e, &id.to_string()))?;
    Ok(Json(info(&session, Detail::Brief)))
}

/// Delete a session (cancelling it if it runs).
#[utoipa::path(delete, path = "/api/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The session store cannot write now", body = Problem, content_type = "application/problem+json"),
        (status = 507, description = "The session store's disk is full: nothing new is accepted until space is freed",
            body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn delete_session(
    State(state): State<AppState>,
    caller: Caller,
    SessionId(id): SessionId,
) -> Result<StatusCode, ApiError> {
    find(&state, &caller, &id).await?;
    let engine = state.engine.clone();
    blocking(move || engine.delete(&id))
        .await?
        .map_err(|e| ApiError::control(e, &id.to_string()))?;
    Ok(StatusCode::NO_CONTENT)
}
