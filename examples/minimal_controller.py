"""The smallest useful external controller, in Python: cruise thrust and zero fins for every
vehicle (level `actuators`), every observation, until `end`. The control benchmark
(`cargo bench --bench control`) times the lockstep with it; it is also a template.

    shoal run scenario.json --controller "python3 examples/minimal_controller.py"
    python3 examples/minimal_controller.py --ws ws://HOST/api/v1/sessions/ID/control
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from shoal_control import main  # noqa: E402

CRUISE = {"thrust_n": 3.86, "stern_rad": 0.0, "rudder_rad": 0.0}


def decide(hello, obs):
    return [CRUISE] * len(obs["vehicles"]), None


if __name__ == "__main__":
    main(decide)
