//! A controller for the external-control tests: the open-loop turn of `remus-turn` (cut to
//! 12 s) flown over the `/control` WebSocket by a test that answers each observation from the
//! same actuator schedule, so that the run must equal `shoal run` of the open loop.

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use shoal::sim::control::{Control, OpenLoop};
use std::time::Duration;
use tokio_tungstenite::tungstenite::{self, Message};

pub type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The open-loop turn, cut to 12 s, with a rudder schedule that switches twice (at multiples
/// of the control period).
pub fn open_loop_doc() -> Value {
    let mut doc =
        serde_json::to_value(shoal::sim::scenario::preset("remus-turn").unwrap()).unwrap();
    doc["duration_s"] = json!(12.0);
    let thrust = doc["control"]["schedule"][0]["thrust_n"].clone();
    doc["control"]["schedule"] = json!([
        {"from_s": 0.0, "thrust_n": thrust, "rudder_deg": 10.0},
        {"from_s": 4.0, "thrust_n": thrust, "rudder_deg": -5.0, "stern_deg": 3.0},
        {"from_s": 8.5, "thrust_n": thrust, "rudder_deg": 0.0}
    ]);
    doc
}

/// The same run under external control at `period_s`, with `extra` control fields.
pub fn external_doc(extra: Value) -> Value {
    let mut doc = open_loop_doc();
    let mut control = json!({"kind": "external", "level": "actuators", "period_s": 0.1});
    for (k, v) in extra.as_object().unwrap() {
        control[k] = v.clone();
    }
    doc["control"] = control;
    doc
}

/// The schedule a controller replays: the open-loop document's.
pub fn schedule() -> OpenLoop {
    let doc: shoal::sim::scenario::Scenario = serde_json::from_value(open_loop_doc()).unwrap();
    match doc.control {
        Control::OpenLoop(ol) => ol,
        _ => unreachable!(),
    }
}

/// A `command` for `step` at time `t_s` from the schedule.
pub fn command(ol: &OpenLoop, step: u64, t_s: f64) -> String {
    let a = ol.command_at(t_s);
    json!({"type": "command", "step": step,
           "vehicles": [{"thrust_n": a.thrust_n, "stern_rad": a.stern_rad, "rudder_rad": a.rudder_rad}]})
    .to_string()
}

/// The next text message as JSON (panics after 10 s).
pub async fn next(ws: &mut Ws) -> Value {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .expect("a message within 10 s")
            .expect("the socket open")
            .unwrap();
        match m {
            Message::Text(t) => return serde_json::from_str(&t).unwrap(),
            Message::Close(_) => panic!("closed"),
            _ => {}
        }
    }
}

/// Sends one text message.
pub async fn send(ws: &mut Ws, text: String) {
    ws.send(Message::Text(text.into())).await.unwrap();
}

/// Drives the session to its end from the schedule; returns the `end` message.
pub async fn drive(ws: &mut Ws, ol: &OpenLoop) -> Value {
    loop {
        let m = next(ws).await;
        match m["type"].as_str().unwrap() {
            "observation" => {
                let (step, t) = (m["step"].as_u64().unwrap(), m["t_s"].as_f64().unwrap());
                send(ws, command(ol, step, t)).await;
            }
            "end" => return m,
            other => panic!("unexpected {other}: {m}"),
        }
    }
}

/// Opens a controller's WebSocket on the server at `base` (`http://...`).
pub async fn connect(base: &str, id: &str) -> Result<Ws, tungstenite::Error> {
    let url = format!("{}/api/v1/sessions/{id}/control", base.replace("http://", "ws://"));
    tokio_tungstenite::connect_async(url).await.map(|(ws, _)| ws)
}
