//! The sweep handlers: submit, list, status, results (CSV or JSON pages), statistics, cancel,
//! delete, and any one variant as a scenario or as a new session.

use super::admission::{check_scenario_limits, check_session_limits, submit};
use super::auth::Caller;
use super::error::ApiError;
use super::extract::{ApiQuery, Body, truncate};
use super::scenarios::ScenarioDocument;
use super::{AppState, blocking, created};
use crate::engine::SweepJob;
use crate::sim::sweep::{Sweep, aggregate, aggregate_by_grid, parse_sweep};
use crate::wire::{self, Problem, SessionInfo, SweepAggregates, SweepInfo, SweepList, SweepRows};
use axum::Json;
use axum::extract::{FromRequestParts, State};
use axum::http::request::Parts;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use std::sync::Arc;
use utoipa::{IntoParams, ToSchema};
use uuid::Uuid;

/// A sweep document (README, "Sweeps"): `base`, `vary`, `samples`, `seed`.
pub struct SweepDocument;

impl utoipa::PartialSchema for SweepDocument {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        utoipa::openapi::ObjectBuilder::new()
            .description(Some(
                "A sweep document: `base` (a scenario document or a preset name), `vary` (axes: \
                 `path` and one of `values`, `uniform` [lo, hi], `normal` {mean, std}; `offset`), \
                 `samples`, `seed`, `name`, `common_random_numbers` (README, \"Sweeps\"). \
                 Unknown fields are refused; problems are refused with 422 and their paths.",
            ))
            .required("base")
            .examples(Some(serde_json::json!({
                "base": "paper-fig1",
                "vary": [
                    {"path": "duration_s", "values": [60]},
                    {"path": "control.gains.k_R", "values": [0.5, 1.0, 1.7, 3.0]},
                    {"path": "vehicles[*].initial.position_m[0]",
                     "normal": {"mean": 0, "std": 2}, "offset": true}
                ],
                "samples": 5,
                "seed": 1
            })))
            .into()
    }
}

impl ToSchema for SweepDocument {}

/// The text of path parameter `name` (`{id}`, `{k}`).
async fn path_param<S: Send + Sync>(
    parts: &mut Parts,
    state: &S,
    name: &str,
) -> Result<String, ApiError> {
    let axum::extract::Path(raw) =
        axum::extract::Path::<Vec<(String, String)>>::from_request_parts(parts, state)
            .await
            .map_err(|e| ApiError::BadRequest(format!("bad path: {}", e.body_text())))?;
    Ok(raw.into_iter().find(|(k, _)| k == name).map(|(_, v)| v).unwrap_or_default())
}

/// The `{id}` of a sweep route.
pub struct SweepId(pub Uuid);

impl<S: Send + Sync> FromRequestParts<S> for SweepId {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let id = path_param(parts, state, "id").await?;
        Uuid::parse_str(&id)
            .map(Self)
            .map_err(|_| ApiError::NotFound(format!("no sweep `{}`", truncate(&id))))
    }
}

/// The `{k}` of a variant route.
pub struct VariantNo(pub u64);

impl<S: Send + Sync> FromRequestParts<S> for VariantNo {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let k = path_param(parts, state, "k").await?;
        k.parse()
            .map(Self)
            .map_err(|_| ApiError::NotFound(format!("no variant `{}`", truncate(&k))))
    }
}

/// The sweep `id` if the caller may see it. On a cluster's API node a sweep admitted by
/// another node is looked up in the shared store (and followed from then on).
async fn find(state: &AppState, caller: &Caller, id: &Uuid) -> Result<Arc<SweepJob>, ApiError> {
    let job = match state.engine.sweep(id) {
        Some(j) => Some(j),
        None => {
            let (engine, id) = (state.engine.clone(), *id);
            blocking(move || engine.find_sweep(&id))
                .await?
                .map_err(|e| ApiError::Internal(format!("looking the sweep up: {e}")))?
        }
    };
    job.filter(|s| caller.may_access(s.owner.as_deref()))
        .ok_or_else(|| ApiError::NotFound(format!("no sweep `{id}`")))
}

/// Parses and validates a sweep body: syntax errors are 400, everything else 422 with paths.
fn parse_body(
    body: &[u8],
    max_variants: u64,
    limits: &crate::sim::scenario::Limits,
) -> Result<Sweep, ApiError> {
    if body.iter().all(u8::is_ascii_whitespace) {
        return Err(ApiError::BadRequest("the body is empty; send a sweep document".into()));
    }
    let text = std::str::from_utf8(body)
        .map_err(|e| ApiError::BadRequest(format!("the body is not UTF-8: {e}")))?;
    if let Err(e) = serde_json::from_str::<serde::de::IgnoredAny>(text) {
        return Err(ApiError::BadRequest(format!("the body is not JSON: {e}")));
    }
    let doc = parse_sweep(text).map_err(ApiError::InvalidSweep)?;
    let sweep = Sweep::new(doc, limits, max_variants).map_err(ApiError::InvalidSweep)?;
    // No controller can attach to a variant: each would wait out its attach timeout and fail.
    if sweep.base().pointer("/control/kind").and_then(serde_json::Value::as_str) == Some("external")
    {
        return Err(ApiError::InvalidSweep(crate::sim::scenario::ScenarioError::single(
            "base.control.kind",
            "a sweep on the service cannot fly an external controller (no controller attaches to \
             a variant): run it with `shoal sweep FILE --controller CMD`",
        )));
    }
    Ok(sweep)
}

/// The caller's cap on variants of their live sweeps together.
fn check_sweep_limits(state: &AppState, caller: &Caller, sweep: &Sweep) -> Result<(), ApiError> {
    let Some(max) = caller.limits().max_sweep_variants else { return Ok(()) };
    let owner = caller.owner();
    let live: u64 = state
        .engine
        .sweeps()
        .iter()
        .filter(|s| s.owner == owner && !s.view().status.is_final())
        .map(|s| s.sweep.total())
        .sum();
    if live + sweep.total() > max {
        return Err(ApiError::QuotaExceeded(format!(
            "your queued and running sweeps have {live} variants and this one {}; you may have \
             at most {max} at once",
            sweep.total()
        )));
    }
    Ok(())
}

/// Submit a sweep: its variants run on the workers when no session is waiting.
#[utoipa::path(post, path = "/api/v1/sweeps", tag = "sweeps",
    request_body(content = SweepDocument, content_type = "application/json"),
    responses(
        (status = 201, description = "Admitted; `Location` names the sweep.", body = SweepInfo,
            headers(("location" = String, description = "The sweep's URL"))),
        (status = 400, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid sweep; `errors` lists each problem with its JSON path",
            body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "Too many live sweeps, or the caller's variant cap",
            body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Shutting down, or the session store cannot write now",
            body = Problem, content_type = "application/problem+json"),
        (status = 507, description = "The session store's disk is full: nothing new is accepted until space is freed",
            body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn create_sweep(
    State(state): State<AppState>,
    caller: Caller,
    Body(body): Body,
) -> Result<Response, ApiError> {
    let engine = state.engine.clone();
    let job = blocking(move || -> Result<Arc<SweepJob>, ApiError> {
        let config = engine.config();
        let sweep = parse_body(&body, config.max_sweep_variants, &config.limits)?;
        let first = sweep.scenario(0, &config.limits).map_err(ApiError::InvalidSweep)?;
        check_scenario_limits(&caller, &first)?;
        check_sweep_limits(&state, &caller, &sweep)?;
        let document: Arc<str> = String::from_utf8_lossy(&body).into();
        // Later variants may differ in steps or vehicles (a swept duration_s): each is held
        // to the caller's caps too, and one beyond them gets an `invalid` row.
        let mine = caller.limits();
        let limits = crate::sim::scenario::Limits {
            max_steps: mine
                .max_steps
                .map_or(config.limits.max_steps, |m| m.min(config.limits.max_steps)),
            max_vehicles: mine
                .max_vehicles
                .map_or(config.limits.max_vehicles, |m| m.min(config.limits.max_vehicles)),
        };
        Ok(engine.submit_sweep(sweep, document, caller.owner(), limits)?)
    })
    .await??;
    let info = SweepInfo::of(&job);
    let location = info.links.self_.clone();
    created(&location, info)
}

/// List sweeps, newest first.
#[utoipa::path(get, path = "/api/v1/sweeps", tag = "sweeps",
    responses((status = 200, description = "The caller's sweeps", body = SweepList)))]
pub async fn list_sweeps(State(state): State<AppState>, caller: Caller) -> Json<SweepList> {
    let sweeps = state
        .engine
        .sweeps()
        .iter()
        .rev()
        .filter(|s| caller.may_access(s.owner.as_deref()))
        .map(|s| SweepInfo::of(s))
        .collect();
    Json(SweepList { sweeps })
}

/// A sweep: status, progress and what its rows hold.
#[utoipa::path(get, path = "/api/v1/sweeps/{id}", tag = "sweeps",
    params(("id" = String, Path, description = "Sweep id (UUID)")),
    responses(
        (status = 200, description = "The sweep", body = SweepInfo),
        (status = 404, description = "No such sweep", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn get_sweep(
    State(state): State<AppState>,
    caller: Caller,
    SweepId(id): SweepId,
) -> Result<Json<SweepInfo>, ApiError> {
    let job = find(&state, &caller, &id).await?;
    Ok(Json(SweepInfo::of(&job)))
}

/// `format` of the results.
#[derive(Debug, Clone, Copy, Deserialize, ToSchema, Default)]
#[serde(rename_all = "lowercase")]
pub enum ResultsFormat {
    /// The CSV of `shoal sweep --out`, rows in variant order.
    #[default]
    Csv,
    /// Pages of rows in completion order.
    Json,
}

/// Format and paging of the results.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ResultsParams {
    /// `csv` (default) or `json`.
    pub format: Option<ResultsFormat>,
    /// JSON only: skip the first `since` rows to finish (the last page's `next_since`; at
    /// most 10⁹).
    #[param(minimum = 0, maximum = 1_000_000_000)]
    pub since: Option<u64>,
    /// JSON only: page size (default 1000, at most 10 000).
    #[param(minimum = 1, maximum = 10000)]
    pub limit: Option<usize>,
}

/// The rows so far: CSV in variant order, or JSON pages in completion order.
#[utoipa::path(get, path = "/api/v1/sweeps/{id}/results", tag = "sweeps",
    params(("id" = String, Path, description = "Sweep id (UUID)"), ResultsParams),
    responses(
        (status = 200, description = "CSV (`variant`, the varied columns, `status`, the metrics, `reason`) or a JSON page",
            content((String = "text/csv"), (SweepRows = "application/json"))),
        (status = 400, description = "Bad query", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such sweep", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn get_results(
    State(state): State<AppState>,
    caller: Caller,
    SweepId(id): SweepId,
    ApiQuery(q): ApiQuery<ResultsParams>,
) -> Result<Response, ApiError> {
    let job = find(&state, &caller, &id).await?;
    let limit = q.limit.unwrap_or(1000);
    if limit == 0 || limit > 10_000 {
        return Err(ApiError::BadRequest("`limit` must be in 1..=10000".into()));
    }
    if q.since.is_some_and(|s| s > 1_000_000_000) {
        return Err(ApiError::BadRequest("`since` must be in 0..=1000000000".into()));
    }
    match q.format.unwrap_or_default() {
        ResultsFormat::Csv => {
            let csv = blocking(move || {
                let mut out = job.sweep.csv_header();
                for row in job.rows_by_variant() {
                    out.push_str(&job.sweep.csv_row(&row));
                }
                out
            })
            .await?;
            Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], csv).into_response())
        }
        ResultsFormat::Json => {
            let since = usize::try_from(q.since.unwrap_or(0)).unwrap_or(usize::MAX);
            let view = job.view();
            let rows = job.rows_since(since, limit);
            let next_since = (since.min(view.done as usize) + rows.len()) as u64;
            let rows = rows.iter().map(|r| wire::SweepRow::new(&job.sweep, r)).collect();
            Ok(Json(SweepRows {
                rows,
                next_since,
                done: view.done,
                total: job.sweep.total(),
                status: view.status.into(),
            })
            .into_response())
        }
    }
}

/// Statistics of the rows so far: overall and per grid point.
#[utoipa::path(get, path = "/api/v1/sweeps/{id}/aggregate", tag = "sweeps",
    params(("id" = String, Path, description = "Sweep id (UUID)")),
    responses(
        (status = 200, description = "Counts and per-metric n, mean, std, min, median, max", body = SweepAggregates),
        (status = 404, description = "No such sweep", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn get_aggregate(
    State(state): State<AppState>,
    caller: Caller,
    SweepId(id): SweepId,
) -> Result<Json<SweepAggregates>, ApiError> {
    let job = find(&state, &caller, &id).await?;
    let out = blocking(move || {
        let rows = job.rows_by_variant();
        SweepAggregates {
            overall: (&aggregate(job.sweep.metric_names(), &rows)).into(),
            grid: aggregate_by_grid(&job.sweep, &rows).iter().map(Into::into).collect(),
        }
    })
    .await?;
    Ok(Json(out))
}

/// Cancel a sweep: committed to the store before the answer, which shows it `cancelled`; no
/// variant starts after this, running ones stop within a chunk and add no row; the rows so far
/// are kept.
#[utoipa::path(post, path = "/api/v1/sweeps/{id}/cancel", tag = "sweeps",
    params(("id" = String, Path, description = "Sweep id (UUID)")),
    responses(
        (status = 200, description = "Cancelled: the store holds it so before this answers", body = SweepInfo),
        (status = 404, description = "No such sweep", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Already ended", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The session store cannot write now", body = Problem, content_type = "application/problem+json"),
        (status = 507, description = "The session store's disk is full: nothing new is accepted until space is freed",
            body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn cancel_sweep(
    State(state): State<AppState>,
    caller: Caller,
    SweepId(id): SweepId,
) -> Result<Json<SweepInfo>, ApiError> {
    let job = find(&state, &caller, &id).await?;
    let engine = state.engine.clone();
    let job = blocking(move || engine.cancel_sweep(&job).map(|()| job)).await??;
    Ok(Json(SweepInfo::of(&job)))
}

/// Delete a sweep and its rows (a live one is cancelled first).
#[utoipa::path(delete, path = "/api/v1/sweeps/{id}", tag = "sweeps",
    params(("id" = String, Path, description = "Sweep id (UUID)")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "No such sweep", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The session store cannot write now", body = Problem, content_type = "application/problem+json"),
        (status = 507, description = "The session store's disk is full: nothing new is accepted until space is freed",
            body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn delete_sweep(
    State(state): State<AppState>,
    caller: Caller,
    SweepId(id): SweepId,
) -> Result<StatusCode, ApiError> {
    find(&state, &caller, &id).await?;
    let engine = state.engine.clone();
    blocking(move || engine.delete_sweep(&id)).await??;
    Ok(StatusCode::NO_CONTENT)
}

fn variant_of(job: &SweepJob, k: u64) -> Result<(), ApiError> {
    if k >= job.sweep.total() {
        return Err(ApiError::NotFound(format!(
            "no variant {k}: the sweep has {} (0 to {})",
            job.sweep.total(),
            job.sweep.total().saturating_sub(1)
        )));
    }
    Ok(())
}

/// Variant `k`'s scenario document, as the sweep builds it.
#[utoipa::path(get, path = "/api/v1/sweeps/{id}/variants/{k}", tag = "sweeps",
    params(("id" = String, Path, description = "Sweep id (UUID)"),
           ("k" = u64, Path, description = "Variant number, from 0")),
    responses(
        (status = 200, description = "The variant's scenario document", body = ScenarioDocument),
        (status = 404, description = "No such sweep or variant", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn get_variant(
    State(state): State<AppState>,
    caller: Caller,
    SweepId(id): SweepId,
    VariantNo(k): VariantNo,
) -> Result<Json<serde_json::Value>, ApiError> {
    let job = find(&state, &caller, &id).await?;
    variant_of(&job, k)?;
    Ok(Json(job.sweep.variant(k).document))
}

/// Run variant `k` as a normal session (frames recorded, streamable) to watch it.
#[utoipa::path(post, path = "/api/v1/sweeps/{id}/variants/{k}/session", tag = "sweeps",
    params(("id" = String, Path, description = "Sweep id (UUID)"),
           ("k" = u64, Path, description = "Variant number, from 0")),
    responses(
        (status = 201, description = "A new session running the variant", body = SessionInfo,
            headers(("location" = String, description = "The session's URL"))),
        (status = 404, description = "No such sweep or variant", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "The variant's scenario is invalid", body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "Queue full, memory budget spent, or a per-user limit", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Shutting down, or the session store cannot write now",
            body = Problem, content_type = "application/problem+json"),
        (status = 507, description = "The session store's disk is full: nothing new is accepted until space is freed",
            body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn create_variant_session(
    State(state): State<AppState>,
    caller: Caller,
    SweepId(id): SweepId,
    VariantNo(k): VariantNo,
) -> Result<Response, ApiError> {
    let job = find(&state, &caller, &id).await?;
    variant_of(&job, k)?;
    let engine = state.engine.clone();
    let session = blocking(move || -> Result<_, ApiError> {
        let limits = &engine.config().limits;
        let document = job.sweep.variant(k).document;
        let scenario = job.sweep.scenario(k, limits).map_err(ApiError::InvalidScenario)?;
        check_scenario_limits(&caller, &scenario)?;
        let gate = state.auth.as_ref().and_then(|a| a.gate(&caller));
        let _counting = gate.as_ref().map(|g| g.lock());
        check_session_limits(&engine, &caller)?;
        let text: Arc<str> = serde_json::to_string_pretty(&document).unwrap_or_default().into();
        submit(&engine, &caller, scenario, text)
    })
    .await??;
    let info = SessionInfo::from_view(&session.view(), wire::Detail::Brief);
    let location = info.links.self_.clone();
    created(&location, info)
}
