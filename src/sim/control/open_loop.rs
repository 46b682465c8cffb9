//! Open-loop control: a piecewise-constant schedule of thrust and fin angles, the same for
//! every vehicle. For model checks, and for users who bring their own controller.

use crate::sim::model::Actuators;
use serde::{Deserialize, Serialize};

/// `"control": {"kind": "open_loop", "schedule": [...]}` (contract).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpenLoop {
    /// Entries sorted by strictly increasing `from_s`, the first at 0.
    pub schedule: Vec<OpenLoopEntry>,
}

/// Commands held from `from_s` until the next entry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpenLoopEntry {
    /// Start of this entry [s].
    pub from_s: f64,
    /// Propeller thrust X_prop [N].
    pub thrust_n: f64,
    /// Stern-plane angle δs [deg]; positive dives.
    #[serde(default)]
    pub stern_deg: f64,
    /// Rudder angle δr [deg]; positive turns to port.
    #[serde(default)]
    pub rudder_deg: f64,
}

impl OpenLoop {
    /// The command in force at time `t_s` (before the fin and thrust limits).
    pub fn command_at(&self, t_s: f64) -> Actuators {
        self.segment_at(t_s).0
    }

    /// The command in force at time `t_s` and the time [s] from which the next entry takes
    /// over (`f64::INFINITY` for the last): until then, [`Self::command_at`] does not change.
    pub fn segment_at(&self, t_s: f64) -> (Actuators, f64) {
        let idx = self.schedule.partition_point(|e| starts_by(e.from_s, t_s));
        let e = self.schedule[idx.saturating_sub(1)];
        let next_s = self.schedule.get(idx).map_or(f64::INFINITY, |n| n.from_s);
        let command = Actuators {
            thrust_n: e.thrust_n,
            stern_rad: e.stern_deg.to_radians(),
            rudder_rad: e.rudder_deg.to_radians(),
        };
        (command, next_s)
    }
}

/// Whether an entry from `from_s` [s] has started by `t_s` [s]. Tolerance: step times are
/// k·dt, which may land a hair below a switching time.
#[inline]
pub(crate) fn starts_by(from_s: f64, t_s: f64) -> bool {
    from_s <= t_s + 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_is_piecewise_constant_from_each_entry() {
        let ol = OpenLoop {
            schedule: vec![
                OpenLoopEntry { from_s: 0.0, thrust_n: 1.0, stern_deg: 0.0, rudder_deg: 0.0 },
                OpenLoopEntry { from_s: 0.3, thrust_n: 2.0, stern_deg: 5.0, rudder_deg: -10.0 },
            ],
        };
        assert_eq!(ol.command_at(0.0).thrust_n, 1.0);
        assert_eq!(ol.command_at(0.29).thrust_n, 1.0);
        // 0.1 * 3 = 0.30000000000000004 and 3 * 0.1 rounding both switch at 0.3.
        assert_eq!(ol.command_at(0.1 * 3.0).thrust_n, 2.0);
        assert_eq!(ol.command_at(0.3 - 1e-12).thrust_n, 2.0);
        let c = ol.command_at(100.0);
        assert_eq!(c.rudder_rad, (-10.0f64).to_radians());
    }
}
