"""An actuator-level controller that flies an `open_loop` schedule exactly as Shoal does:
the same thrust and fin angles at the same steps, so the run's CSV equals the built-in
`open_loop` run's, byte for byte. The proof that the protocol adds nothing.

    python3 examples/open_loop_replica.py SCHEDULE.json   # an open_loop scenario document

It reads the schedule from the open_loop scenario given as its argument (the external
scenario it flies is the same document with `control` replaced).
"""

import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from shoal_control import main  # noqa: E402


def load_schedule(path):
    with open(path) as f:
        doc = json.load(f)
    return doc["control"]["schedule"]


def entry_at(schedule, t_s):
    # Shoal's rule: an entry from `from_s` has started by t when from_s <= t + 1e-9.
    current = schedule[0]
    for e in schedule:
        if e["from_s"] <= t_s + 1e-9:
            current = e
    return current


def make_decide(schedule):
    def decide(hello, obs):
        e = entry_at(schedule, obs["t_s"])
        one = {
            "thrust_n": float(e["thrust_n"]),
            # math.radians is x * (pi / 180), as Rust's to_radians.
            "stern_rad": math.radians(e.get("stern_deg", 0.0)),
            "rudder_rad": math.radians(e.get("rudder_deg", 0.0)),
        }
        return [dict(one) for _ in obs["vehicles"]], None

    return decide


if __name__ == "__main__":
    args = [a for a in sys.argv[1:]]
    path = args.pop(0)
    main(make_decide(load_schedule(path)), args)
