//! Built-in scenarios, each a complete document a user can print, edit and run.

use super::{DivergenceLimits, InitialState, Scenario, VehicleSpec};
use crate::sim::control::{Control, OpenLoop, OpenLoopEntry};
use std::collections::BTreeMap;

/// Every preset name, in the order `shoal presets` lists them.
pub const PRESET_NAMES: &[&str] = &["remus-turn", "remus-dive", "remus-trim"];

/// Names of the presets.
pub fn preset_names() -> &'static [&'static str] {
    PRESET_NAMES
}

/// The preset called `name`.
pub fn preset(name: &str) -> Option<Scenario> {
    match name {
        "remus-turn" => Some(open_loop_remus(
            "remus-turn",
            "Turning circle: one REMUS 100 at 1.5 m/s, nominal thrust 3.86 N with its propeller \
             torque, rudder +10 deg (turns to port) for 60 s. Reproduces the reference run \
             turn_neutral.",
            1.5,
            BTreeMap::new(),
            0.0,
            10.0,
        )),
        "remus-dive" => Some(open_loop_remus(
            "remus-dive",
            "Dive: one REMUS 100 at 1.5 m/s, nominal thrust 3.86 N with its propeller torque, \
             stern plane +5 deg (dives) for 60 s. Reproduces the reference run dive_neutral.",
            1.5,
            BTreeMap::new(),
            5.0,
            0.0,
        )),
        "remus-trim" => Some(open_loop_remus(
            "remus-trim",
            "Trim: one REMUS 100 at its equilibrium speed 1.5436 m/s (thrust 3.86 N balancing \
             X_u|u| drag), torque-compensated propeller, fins at 0. The model is open-loop \
             unstable, but started exactly at trim it stays there.",
            (3.86f64 / 1.62).sqrt(),
            BTreeMap::from([("prop_torque_per_thrust_m".to_string(), Some(0.0))]),
            0.0,
            0.0,
        )),
        _ => None,
    }
}

fn open_loop_remus(
    name: &str,
    description: &str,
    u_mps: f64,
    params: BTreeMap<String, Option<f64>>,
    stern_deg: f64,
    rudder_deg: f64,
) -> Scenario {
    Scenario {
        name: name.to_string(),
        description: description.to_string(),
        duration_s: 60.0,
        dt_s: 0.01,
        record_every_s: Some(0.5),
        realtime_factor: None,
        vehicles: vec![VehicleSpec {
            model: "remus100".to_string(),
            params,
            initial: InitialState {
                position_m: [0.0; 3],
                attitude_deg: [0.0; 3],
                velocity_mps: [u_mps, 0.0, 0.0],
                rates_dps: [0.0; 3],
            },
        }],
        control: Control::OpenLoop(OpenLoop {
            schedule: vec![OpenLoopEntry { from_s: 0.0, thrust_n: 3.86, stern_deg, rudder_deg }],
        }),
        divergence: DivergenceLimits::default(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::{Limits, parse_scenario};

    #[test]
    fn every_preset_validates_and_round_trips_through_json() {
        for name in PRESET_NAMES {
            let s = preset(name).unwrap();
            assert_eq!(&s.name, name);
            s.validate(&Limits::default()).unwrap();
            let back = parse_scenario(&s.to_json_pretty()).unwrap();
            assert_eq!(back, s, "{name}");
        }
    }
}
