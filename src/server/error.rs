//! The one error type of the HTTP API, written as `application/problem+json` (RFC 9457), and
//! the middleware that makes every error response one (with the request id and path).

use crate::engine::{ControlError, RerunError, SubmitError};
use crate::sim::scenario::ScenarioError;
use crate::wire::{FieldProblem, Problem};
use axum::body::Body;
use axum::extract::Request;
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

/// Media type of problem bodies.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// Everything a request can fail with. Each variant maps to one status in `status()`.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// Malformed request: bad JSON syntax, bad query parameter, not a WebSocket upgrade.
    #[error("{0}")]
    BadRequest(String),
    /// A well-formed document that is not a valid scenario (each problem with its path).
    #[error("invalid scenario: {0}")]
    InvalidScenario(ScenarioError),
    /// A well-formed document that is not a valid sweep (each problem with its path).
    #[error("invalid sweep: {0}")]
    InvalidSweep(ScenarioError),
    /// An operator's command that does not apply (each problem with its path).
    #[error("invalid command: {0}")]
    InvalidCommand(ScenarioError),
    /// No valid bearer token (or stream ticket) with auth on.
    #[error("{0}")]
    Unauthorized(String),
    /// Refused whoever asks (a write or a WebSocket from an origin not allowed).
    #[error("{0}")]
    Forbidden(String),
    /// The `Host` names no name this server answers to (DNS rebinding; `--allowed-host`).
    #[error("{0}")]
    MisdirectedRequest(String),
    /// A state-changing request whose body is not JSON.
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// The request target is longer than the limit.
    #[error("the request target is {len_bytes} bytes long; the limit is {limit_bytes}")]
    UriTooLong {
        /// Its length [bytes].
        len_bytes: usize,
        /// The limit [bytes].
        limit_bytes: usize,
    },
    /// The request headers are larger, or more, than the limit.
    #[error("{0}")]
    HeadersTooLarge(String),
    /// No such resource.
    #[error("{0}")]
    NotFound(String),
    /// The request does not apply to the resource's state.
    #[error("{0}")]
    Conflict(String),
    /// The body is larger than the limit.
    #[error("the request body exceeds the limit of {limit_bytes} bytes")]
    PayloadTooLarge {
        /// The limit [bytes].
        limit_bytes: usize,
    },
    /// Admission control refused the session; retry later.
    #[error("{detail}")]
    TooManyRequests {
        /// Why.
        detail: String,
        /// Seconds to wait (`Retry-After`).
        retry_after_s: u64,
    },
    /// A per-user limit refused the submission (a scenario larger than the user may run).
    #[error("{0}")]
    QuotaExceeded(String),
    /// The server is shutting down or not ready, or its store cannot write now.
    #[error("{0}")]
    Unavailable(String),
    /// The store's disk is full: no new work until space is freed.
    #[error("{0}")]
    InsufficientStorage(String),
    /// A bug; the detail goes to the log, never to the client.
    #[error("internal error: {0}")]
    Internal(String),
}

impl ApiError {
    /// HTTP status of each variant.
    pub fn status(&self) -> StatusCode {
        match self {
            Self::BadRequest(_) => StatusCode::BAD_REQUEST,
            Self::InvalidScenario(_) | Self::InvalidSweep(_) | Self::InvalidCommand(_) => {
                StatusCode::UNPROCESSABLE_ENTITY
            }
            Self::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            Self::Forbidden(_) => StatusCode::FORBIDDEN,
            Self::MisdirectedRequest(_) => StatusCode::MISDIRECTED_REQUEST,
            Self::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::UriTooLong { .. } => StatusCode::URI_TOO_LONG,
            Self::HeadersTooLarge(_) => StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::Conflict(_) => StatusCode::CONFLICT,
            Self::PayloadTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            Self::TooManyRequests { .. } | Self::QuotaExceeded(_) => StatusCode::TOO_MANY_REQUESTS,
            Self::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            Self::InsufficientStorage(_) => StatusCode::INSUFFICIENT_STORAGE,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    fn kind(&self) -> &'static str {
        match self {
            Self::BadRequest(_) => "bad-request",
            Self::InvalidScenario(_) => "invalid-scenario",
            Self::InvalidSweep(_) => "invalid-sweep",
            Self::InvalidCommand(_) => "invalid-command",
            Self::Unauthorized(_) => "unauthorized",
            Self::Forbidden(_) => "forbidden",
            Self::MisdirectedRequest(_) => "misdirected-request",
            Self::UnsupportedMediaType(_) => "unsupported-media-type",
            Self::UriTooLong { .. } => "uri-too-long",
            Self::HeadersTooLarge(_) => "headers-too-large",
            Self::NotFound(_) => "not-found",
            Self::Conflict(_) => "conflict",
            Self::PayloadTooLarge { .. } => "payload-too-large",
            Self::TooManyRequests { .. } => "too-many-requests",
            Self::QuotaExceeded(_) => "quota-exceeded",
            Self::Unavailable(_) => "unavailable",
            Self::InsufficientStorage(_) => "insufficient-storage",
            Self::Internal(_) => "internal",
        }
    }

    /// The problem body of this error.
    pub fn problem(&self) -> Problem {
        let status = self.status();
        let (detail, errors) = match self {
            Self::InvalidScenario(e) | Self::InvalidSweep(e) | Self::InvalidCommand(e) => (
                format!(
                    "the {} has {} problem(s): {e}",
                    match self {
                        Self::InvalidSweep(_) => "sweep",
                        Self::InvalidCommand(_) => "command",
                        _ => "scenario",
                    },
                    e.errors.len()
                ),
                Some(
                    e.errors
                        .iter()
                        .map(|f| FieldProblem { path: f.path.clone(), message: f.message.clone() })
                        .collect(),
                ),
            ),
            Self::Internal(_) => {
                ("the server failed; the request id identifies it in the log".into(), None)
            }
            other => (other.to_string(), None),
        };
        Problem {
            kind: problem_type(self.kind()),
            title: status.canonical_reason().unwrap_or("Error").to_string(),
            status: status.as_u16(),
            detail,
            instance: None,
            request_id: None,
            errors,
        }
    }
}

/// The `type` URI of a kind of problem.
pub fn problem_type(kind: &str) -> String {
    format!("urn:shoal:problem:{kind}")
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let Self::Internal(detail) = &self {
            tracing::error!("internal error: {detail}");
        }
        let mut response = problem_response(&self.problem());
        if let Self::TooManyRequests { retry_after_s, .. } = &self {
            response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(*retry_after_s));
        }
        if let Self::Unauthorized(_) = &self {
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"shoal\""),
            );
        }
        response
    }
}

fn problem_response(problem: &Problem) -> Response {
    let body = serde_json::to_vec(problem).unwrap_or_default();
    let status = StatusCode::from_u16(problem.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    (status, [(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON))], body).into_response()
}

impl From<SubmitError> for ApiError {
    fn from(e: SubmitError) -> Self {
        match e {
            SubmitError::Invalid(e) => Self::InvalidScenario(e),
            SubmitError::QueueFull { retry_after_s, .. }
            | SubmitError::MemoryFull { retry_after_s }
            | SubmitError::UserMemoryFull { retry_after_s, .. } => {
                Self::TooManyRequests { detail: e.to_string(), retry_after_s }
            }
            SubmitError::ShuttingDown => Self::Unavailable(e.to_string()),
            SubmitError::StoreFull(_) => Self::store_full(),
            SubmitError::Storage(_) => Self::store_unavailable(),
        }
    }
}

impl From<crate::engine::SweepError> for ApiError {
    fn from(e: crate::engine::SweepError) -> Self {
        use crate::engine::SweepError as E;
        match e {
            E::ShuttingDown => Self::Unavailable(e.to_string()),
            E::TooMany(_) => Self::TooManyRequests { detail: e.to_string(), retry_after_s: 60 },
            E::NotFound => Self::NotFound(e.to_string()),
            E::Ended => Self::Conflict(e.to_string()),
            E::StoreFull(_) => Self::store_full(),
            E::Storage(_) => Self::store_unavailable(),
        }
    }
}

impl ApiError {
    /// `507`: the store's disk is full (what the store said is in the log).
    pub fn store_full() -> Self {
        Self::InsufficientStorage(
            "the session store's disk is full: nothing new is accepted (sessions, sweeps, \
             re-runs, cancels of sweeps) until space is freed on it; stored runs are still \
             served"
                .into(),
        )
    }

    /// `503`: the store cannot write now for another reason (in the log).
    pub fn store_unavailable() -> Self {
        Self::Unavailable(
            "the session store cannot write now; try again later (the server's log says why)"
                .into(),
        )
    }
}

impl ApiError {
    /// The error for a refused re-run of session `id`.
    pub fn rerun(e: RerunError, id: &str) -> Self {
        match e {
            RerunError::Control(c) => Self::control(c, id),
            RerunError::Submit(s) => s.into(),
        }
    }

    /// The error for a control request on session `id`.
    pub fn control(e: ControlError, id: &str) -> Self {
        match e {
            ControlError::NotFound => Self::NotFound(format!("no session `{id}`")),
            ControlError::Ended => Self::Conflict(format!("session `{id}` has already ended")),
            ControlError::NotEnded => {
                Self::Conflict(format!("session `{id}` has not ended; cancel it first"))
            }
            ControlError::StoreFull => Self::store_full(),
            ControlError::Storage => Self::store_unavailable(),
        }
    }
}

/// Middleware: every error response leaves as problem+json with `instance` and `request_id`,
/// whoever produced it (a handler, a rejection, the timeout, the body limit, a panic).
pub async fn problem_details(request: Request, next: Next) -> Response {
    let request_id =
        request.headers().get("x-request-id").and_then(|v| v.to_str().ok()).map(str::to_string);
    // A path over the URI limit is not echoed whole.
    let path: String = request.uri().path().chars().take(1024).collect();
    let response = next.run(request).await;
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    let is_problem = response
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(PROBLEM_JSON.as_bytes()));
    let (mut parts, body) = response.into_parts();
    let mut problem = if is_problem {
        let bytes = axum::body::to_bytes(body, 1 << 20).await.unwrap_or_default();
        serde_json::from_slice::<Problem>(&bytes).ok()
    } else {
        None
    }
    .unwrap_or_else(|| {
        let kind = match status {
            StatusCode::NOT_FOUND => "not-found",
            StatusCode::UNAUTHORIZED => "unauthorized",
            StatusCode::FORBIDDEN => "forbidden",
            StatusCode::METHOD_NOT_ALLOWED => "method-not-allowed",
            StatusCode::PAYLOAD_TOO_LARGE => "payload-too-large",
            StatusCode::REQUEST_TIMEOUT => "timeout",
            StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported-media-type",
            s if s.is_server_error() => "internal",
            _ => "bad-request",
        };
        let detail = match status {
            StatusCode::NOT_FOUND => format!("no resource at `{path}`"),
            StatusCode::METHOD_NOT_ALLOWED => format!("`{path}` does not take this method"),
            StatusCode::REQUEST_TIMEOUT => "the request took too long".to_string(),
            s if s.is_server_error() => {
                "the server failed; the request id identifies it in the log".to_string()
            }
            s => s.canonical_reason().unwrap_or("bad request").to_lowercase(),
        };
        Problem {
            kind: problem_type(kind),
            title: status.canonical_reason().unwrap_or("Error").to_string(),
            status: status.as_u16(),
            detail,
            instance: None,
            request_id: None,
            errors: None,
        }
    });
    problem.instance = Some(path);
    problem.request_id = request_id;
    let body = serde_json::to_vec(&problem).unwrap_or_default();
    parts.headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(parts, Body::from(body))
}
