"""The Shoal external-controller protocol in a few lines: JSON objects, one per line over
stdin/stdout (`shoal run scenario.json --controller "python3 my_controller.py"`), or one per
WebSocket text message (`GET /api/v1/sessions/{id}/control`). Standard library only, plus the
`websockets` package for the service form.

A controller is a function `decide(hello, observation) -> (vehicles, log)`: `vehicles` is one
dict per vehicle (`thrust_n`, `stern_rad`, `rudder_rad` at level `actuators`; `speed_mps`,
`depth_m` or `pitch_rad`, `heading_rad` or `yaw_rate_radps` at level `autopilot`), `log` a
dict stored with the run as a `controller_log` event, or None.
"""

import json
import sys


def command(step, vehicles, log=None):
    msg = {"type": "command", "step": step, "vehicles": vehicles}
    if log is not None:
        msg["log"] = log
    return json.dumps(msg, separators=(",", ":"))


def run_stdio(decide):
    """Answers every observation on stdin until `end`; returns the `end` message."""
    hello = None
    out = sys.stdout
    for line in sys.stdin:
        msg = json.loads(line)
        kind = msg["type"]
        if kind == "hello":
            hello = msg
        elif kind == "observation":
            vehicles, log = decide(hello, msg)
            out.write(command(msg["step"], vehicles, log))
            out.write("\n")
            out.flush()
        elif kind == "error":
            print(f"refused: {msg['path']}: {msg['message']}", file=sys.stderr)
        elif kind == "end":
            return msg
    return None


async def run_websocket_async(url, decide, headers=None):
    import websockets

    kwargs = {"max_size": 16 << 20}
    if headers:
        kwargs["additional_headers"] = headers
    async with websockets.connect(url, **kwargs) as ws:
        hello = None
        async for text in ws:
            msg = json.loads(text)
            kind = msg["type"]
            if kind == "hello":
                hello = msg
            elif kind == "observation":
                vehicles, log = decide(hello, msg)
                await ws.send(command(msg["step"], vehicles, log))
            elif kind == "error":
                print(f"refused: {msg['path']}: {msg['message']}", file=sys.stderr)
            elif kind == "end":
                return msg
    return None


def run_websocket(url, decide, headers=None):
    """Attaches to a session's /control URL and answers until `end`; returns it."""
    import asyncio

    return asyncio.run(run_websocket_async(url, decide, headers))


def main(decide, argv=None):
    """`--ws URL` attaches to a session; otherwise stdin/stdout. Prints the `end` message."""
    argv = sys.argv[1:] if argv is None else argv
    if "--ws" in argv:
        end = run_websocket(argv[argv.index("--ws") + 1], decide)
        print(json.dumps(end))
    else:
        end = run_stdio(decide)
        print(json.dumps(end), file=sys.stderr)
    return end
