"""A guidance-level leader-follower controller over Shoal's REMUS 100 autopilot.

Each vehicle steers for a point on its virtual leader's path: the velocity it asks for is the
leader's velocity plus K times the position error, v = V_d + K (P_d - p), saturated to
MAX_CORRECTION_MPS. The autopilot gets that velocity's horizontal speed and heading, and the
leader's depth (plus the vertical correction, clamped to 0-100 m). With
`remus-realistic-external.json` (the paper's formation at 1.5 m/s) it holds every vehicle
within a few metres of its leader; the final range errors are stored as its log.

    shoal run examples/remus-realistic-external.json \\
        --controller "python3 examples/leader_follower.py"
    python3 examples/leader_follower.py --ws ws://127.0.0.1:8080/api/v1/sessions/ID/control
"""

import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from shoal_control import main  # noqa: E402

K_PER_S = 0.15  # position gain [1/s]
MAX_CORRECTION_MPS = 0.8  # largest correction added to the leader's velocity [m/s]
MIN_SPEED_MPS, MAX_SPEED_MPS = 0.5, 2.5


def decide(hello, obs):
    vehicles = []
    ranges = []
    for v in obs["vehicles"]:
        leader = v["leader"]
        p, pd, vd = v["position_m"], leader["position_m"], leader["velocity_mps"]
        # The leader as last received, moved on by its age (dead reckoning of the leader).
        pd = [pd[k] + vd[k] * leader["age_s"] for k in range(3)]
        e = [pd[k] - p[k] for k in range(3)]
        ranges.append(math.sqrt(sum(x * x for x in e)))
        corr = [K_PER_S * x for x in e]
        norm = math.sqrt(sum(x * x for x in corr))
        if norm > MAX_CORRECTION_MPS:
            corr = [x * MAX_CORRECTION_MPS / norm for x in corr]
        want = [vd[k] + corr[k] for k in range(3)]
        speed = math.hypot(want[0], want[1])
        vehicles.append(
            {
                "speed_mps": min(max(speed, MIN_SPEED_MPS), MAX_SPEED_MPS),
                "depth_m": min(max(pd[2] + 2.0 * corr[2], 0.0), 100.0),
                "heading_rad": math.atan2(want[1], want[0]),
            }
        )
    # Log the range errors once per simulated 10 s (logs are stored as events).
    log = None
    if obs["step"] % round(10.0 / hello["dt_s"]) == 0:
        log = {"range_m": [round(r, 3) for r in ranges]}
    return vehicles, log


if __name__ == "__main__":
    main(decide)
