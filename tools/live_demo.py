"""A live mission against the simulated robot team, on 127.0.0.1 (``make live-demo``).

    .venv/bin/python tools/live_demo.py [--mission missions/robot-demo.json] [--out runs/live-demo.mcap]

It does what a newcomer would do by hand before wiring real robots, in two terminals:

    python -m adapters.robot.sim_team --mission missions/robot-demo.json --endpoint tcp/127.0.0.1:7447
    corelnav live missions/robot-demo.json --out runs/live-demo.mcap

The team (one process per robot, each serving Nav2's ``NavigateToPose`` action and
publishing ``/tf_static``) listens on the mission's endpoint; ``corelnav live`` connects
to it over Zenoh with multicast scouting off. Afterwards the log is checked with
``corelnav replay --check``. The team is always stopped, however the run ends.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def port_free(host: str, port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def start_team(mission: Path, endpoint: str, robot: str) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "adapters.robot.sim_team", "--mission", str(mission), "--endpoint", endpoint,
           "--robots", robot]
    print(f"$ python -m adapters.robot.sim_team --mission {mission} --endpoint {endpoint} --robots {robot} &", flush=True)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    ready = threading.Event()
    first: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        first.append(proc.stdout.readline().strip())
        ready.set()

    threading.Thread(target=read, daemon=True).start()
    if not ready.wait(60) or first != ["READY"]:
        proc.kill()
        raise SystemExit(f"live-demo: the simulated robot {robot} did not start (it said {first})")
    return proc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--mission", default="missions/robot-demo.json")
    ap.add_argument("--out", default="runs/live-demo.mcap")
    ap.add_argument("--ticks", type=int, default=None, help="tick budget (default the mission's)")
    args = ap.parse_args(argv)
    mission = Path(args.mission)
    spec = json.loads(mission.read_text())
    bridge = spec.get("bridge") or {}
    endpoints = list(bridge.get("endpoints") or [])
    robots = [r["id"] for r in spec["robots"]]
    if len(endpoints) != len(robots) and len(endpoints) != 1:
        raise SystemExit(f"live-demo: {mission}: expected one endpoint, or one per robot, in bridge.endpoints")
    ends = endpoints if len(endpoints) == len(robots) else []
    team: list[subprocess.Popen[str]] = []
    try:
        if not ends:  # one endpoint: the whole team in one process listens there
            host, port = endpoints[0].split("/", 1)[1].rsplit(":", 1)
            if not port_free(host, int(port)):
                raise SystemExit(f"live-demo: {endpoints[0]} is in use (another team or a Zenoh router?); stop it or edit {mission}")
            team.append(start_team(mission, endpoints[0], ",".join(robots)))
        else:
            for ep, r in zip(ends, robots, strict=True):
                team.append(start_team(mission, ep, r))
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        live = [str(BIN / "corelnav"), "live", str(mission), "--out", args.out]
        if args.ticks is not None:
            live += ["--ticks", str(args.ticks)]
        print("$", " ".join(["corelnav", *live[1:]]), flush=True)
        rc = subprocess.call(live, cwd=ROOT)
        if rc != 0:
            return rc
    finally:
        for p in team:
            p.terminate()
        for p in team:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    check = [str(BIN / "corelnav"), "replay", args.out, "--check"]
    print("$", " ".join(["corelnav", *check[1:]]), flush=True)
    return subprocess.call(check, cwd=ROOT)


if __name__ == "__main__":
    sys.exit(main())
