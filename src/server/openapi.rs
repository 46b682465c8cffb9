//! The OpenAPI document, generated from the handlers' annotations. `api/openapi.json` is this
//! document, committed; `tests/service.rs` fails when they differ (regenerate with
//! `UPDATE_OPENAPI=1 cargo test --test service`).

use super::{auth, control, operator, ops, scenarios, sessions, sweeps, trajectory, ws};
use crate::wire;
use utoipa::OpenApi;

/// The service's API.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "Shoal simulation service",
        description = "Formation-control simulations of underactuated AUVs as sessions: submit a \
            scenario, stream its frames over a WebSocket, fetch its status, summary and \
            trajectory. Errors are application/problem+json (RFC 9457). The WebSocket messages \
            are documented in api/README.md.",
        license(name = "see repository"),
    ),
    paths(
        sessions::create_session,
        sessions::list_sessions,
        sessions::get_session,
        sessions::get_session_scenario,
        sessions::cancel_session,
        sessions::rerun_session,
        sessions::pause_session,
        sessions::resume_session,
        sessions::delete_session,
        trajectory::get_trajectory,
        ws::stream,
        control::control,
        control::get_commands,
        operator::post_command,
        operator::get_operator_commands,
        sweeps::create_sweep,
        sweeps::list_sweeps,
        sweeps::get_sweep,
        sweeps::get_results,
        sweeps::get_aggregate,
        sweeps::cancel_sweep,
        sweeps::delete_sweep,
        sweeps::get_variant,
        sweeps::create_variant_session,
        auth::create_stream_ticket,
        scenarios::list_presets,
        scenarios::get_preset,
        scenarios::validate_scenario,
        ops::healthz,
        ops::readyz,
        ops::metrics,
    ),
    components(schemas(
        wire::SessionStatus,
        wire::SessionInfo,
        wire::ControlInfo,
        wire::SessionPage,
        wire::Progress,
        wire::SessionLinks,
        wire::PresetList,
        wire::PresetItem,
        wire::ValidationOk,
        wire::Health,
        wire::Problem,
        wire::FieldProblem,
        wire::Encoding,
        wire::HelloMsg,
        wire::FrameMsgOwned,
        wire::VehicleMsg,
        wire::ErrorsMsg,
        wire::LeaderMsg,
        wire::ActuatorsMsg,
        wire::SaturatedMsg,
        wire::GapMsg,
        wire::EndMsg,
        wire::AckMsg,
        wire::OperatorAccepted,
        wire::ClientMsg,
        scenarios::ScenarioDocument,
        trajectory::TrajectoryFormat,
        trajectory::TrajectoryRows,
        auth::StreamTicket,
        wire::SweepStatus,
        wire::SweepInfo,
        wire::SweepLinks,
        wire::SweepList,
        wire::SweepRows,
        wire::SweepAggregates,
        sweeps::SweepDocument,
        sweeps::ResultsFormat,
    )),
    modifiers(&BearerAuth, &EdgeResponses),
    security((), ("bearer" = [])),
    tags(
        (name = "sessions", description = "Simulation sessions and their streams"),
        (name = "sweeps", description = "Sweeps and Monte Carlo: many variants of a scenario, one row of metrics each"),
        (name = "presets", description = "Built-in scenarios"),
        (name = "scenarios", description = "Scenario documents"),
        (name = "operations", description = "Health, readiness, metrics"),
    )
)]
pub struct ApiDoc;

/// The bearer scheme of `serve --auth-tokens` (README, "Team access"). Security is optional
/// (`{}` or `bearer`) at the document level: without the flag no route needs a token.
struct BearerAuth;

impl utoipa::Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some(
                        "With `serve --auth-tokens`: `Authorization: Bearer TOKEN` on every \
                         route but /healthz and /readyz (the stream also takes `?ticket=`).",
                    ))
                    .build(),
            ),
        );
    }
}

/// The refusals of the middleware in front of every route (`head`, `origin`), defined once
/// under `components.responses` and referred to by each operation they apply to: `414`/`431`
/// (request head limits) on all; `421` (`Host` not served) on all but `/healthz` and
/// `/readyz`; `403` (foreign `Origin`) on the state-changing ones; `415` (body not JSON) on
/// those that take a body.
struct EdgeResponses;

impl utoipa::Modify for EdgeResponses {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};
        let shared = [
            ("UriTooLong", "Request target over 8 KiB"),
            ("HeadersTooLarge", "Request headers over 32 KiB or 100 lines"),
            (
                "MisdirectedRequest",
                "`Host` names no host this server answers to (`--allowed-host`)",
            ),
            ("ForeignOrigin", "`Origin` neither the server's own nor allowed by `--cors-origin`"),
            ("NotJson", "The body is not `Content-Type: application/json`"),
        ];
        let components = openapi.components.get_or_insert_with(Default::default);
        for (name, description) in shared {
            let content = ContentBuilder::new().schema(Some(Ref::from_schema_name("Problem")));
            let response = ResponseBuilder::new()
                .description(description)
                .content(super::PROBLEM_JSON, content.build())
                .build();
            components.responses.insert(name.to_string(), RefOr::T(response));
        }
        for (path, item) in openapi.paths.paths.iter_mut() {
            let probe = path == "/healthz" || path == "/readyz";
            let reads = item.get.iter_mut().map(|op| (op, false));
            let writes = [&mut item.post, &mut item.put, &mut item.patch, &mut item.delete]
                .into_iter()
                .flatten()
                .map(|op| (op, true));
            for (op, changes_state) in reads.chain(writes) {
                let mut refer = |status: &str, name: &str| {
                    let to = Ref::new(format!("#/components/responses/{name}"));
                    op.responses.responses.entry(status.to_string()).or_insert(RefOr::Ref(to));
                };
                refer("414", "UriTooLong");
                refer("431", "HeadersTooLarge");
                if !probe {
                    refer("421", "MisdirectedRequest");
                }
                if changes_state {
                    refer("403", "ForeignOrigin");
                }
                if op.request_body.is_some() {
                    refer("415", "NotJson");
                }
            }
        }
    }
}

/// The document as pretty JSON with a final newline (the committed file's exact bytes).
pub fn openapi_json() -> String {
    let mut doc = ApiDoc::openapi();
    doc.info.version = env!("CARGO_PKG_VERSION").to_string();
    let mut text = doc.to_pretty_json().unwrap_or_default();
    text.push('\n');
    text
}
