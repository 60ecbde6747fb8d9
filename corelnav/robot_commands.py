"""``corelnav live`` and ``corelnav ingest``: the robot bridge's commands.

Register them in ``corelnav/cli.py`` with::

    from corelnav.robot_commands import ingest, live
    main.add_command(live)
    main.add_command(ingest)

``live MISSION`` runs the mission closed-loop on the robots named in the mission's
``bridge`` section (see docs/robots.md); Ctrl-C or SIGTERM stop the robots and close the
log with ``MissionEnded(reason="interrupted")``. ``ingest BAG --mission M --out LOG``
turns a recorded ROS 2 bag into an engine log (open loop). Exit codes follow the CLI
contract: 0 success, 2 bad input (one line on stderr, :class:`corelnav.errors.UserError`),
including robots that cannot be reached (the endpoints are input). Both need the robot
extra (``live``: Zenoh and rosbags; ``ingest``: rosbags), checked before anything runs.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from corelnav import choices
from corelnav.endings import ended_line
from corelnav.errors import Command, UserError, signals_as_interrupt
from corelnav.extras import require
from corelnav.viz.view_option import ViewTarget, view_option


@click.command(cls=Command)
@click.argument("mission_path", metavar="MISSION")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Log file to write (.mcap). Default: runs/NAME-PRESET-live.mcap.")
@click.option("--policy", "preset", type=click.Choice(choices.PRESETS), default="corelnav", show_default=True,
              help="Policy preset.")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Policy setting on top of the preset, e.g. joint.w_u=1.5 (repeatable).")
@click.option("--ticks", type=int, default=None, help="Tick budget (at most the mission's).")
@click.option("--json", "as_json", is_flag=True,
              help="Print one JSON object: log, digest, ticks, reason, outcome, rejected_goals.")
@view_option
def live(mission_path: str, out: str | None, preset: str, sets: tuple[str, ...], ticks: int | None, as_json: bool,
         view: ViewTarget | None) -> None:
    """Run MISSION on ROS 2 robots through the Zenoh bridge and record its log."""
    require("robot", why="Zenoh and ROS 2 messages")
    from adapters.robot.bridge import RobotAdapter, RobotBridgeError
    from corelnav.providers import build_gateway, models_info
    from corelnav.viz.live import watch
    from engine.mission import load_mission
    from engine.policies.config import parse_set_options
    from engine.policies.presets import make_policy, prepare_mission
    from engine.runtime import run_mission

    if ticks is not None and ticks < 1:
        raise UserError(f"--ticks: expected a positive number, got {ticks}")
    mission = load_mission(mission_path).model_copy(update={"backend": "robot"})
    policy = make_policy(preset, parse_set_options(sets))
    mission = prepare_mission(mission, policy.config)
    adapter = RobotAdapter(mission)
    out_path = out or str(Path("runs") / f"{mission.name}-{preset}-live.mcap")
    try:
        with signals_as_interrupt(), watch(view) as viewer:  # --view: a listener, closed however the run ends
            result = run_mission(mission, adapter, policy, build_gateway(mission.models), out=out_path, ticks=ticks,
                                 models_info=models_info(mission.models), listeners=viewer.listeners, on_tick=viewer.on_tick)
    except RobotBridgeError as e:
        raise UserError(f"{mission_path}: {e}") from None
    except KeyboardInterrupt:
        click.echo(f"interrupted; robots stopped; log: {out_path}", err=True)
        raise SystemExit(130) from None
    if as_json:
        click.echo(json.dumps({"log": out_path, "digest": result.digest, "ticks": result.ticks + 1, "last_tick": result.ticks, "reason": result.reason,
                               "outcome": result.outcome, "rejected_goals": len(adapter.rejected)}, sort_keys=True, default=str))
        return
    click.echo(f"mission {mission.name}: {ended_line(result.reason, result.ticks, result.events)}")
    for tid, t in sorted(result.outcome.get("tasks", {}).items()):
        by = f" by {t['closed_by']} at tick {t['tick']}" if t.get("closed_by") else ""
        click.echo(f"  task {tid}: {t.get('status')}{by}")
    if adapter.rejected:
        click.echo(f"  {len(adapter.rejected)} goal(s) refused (farther than the bridge's max_goal_distance_m)")
    click.echo(f"log: {out_path}")
    click.echo(f"digest: {result.digest}")


@click.command(cls=Command)
@click.argument("bag", metavar="BAG")
@click.option("--mission", "mission_path", required=True, help="Mission file (tasks, robots, bridge topics).")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Engine log to write (.mcap).")
@click.option("--policy", "preset", type=click.Choice(choices.PRESETS), default="corelnav", show_default=True,
              help="Policy preset that decides at every tick (its commands are logged, not executed).")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE", help="Policy setting on top of the preset (repeatable).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object: log, digest, ticks, events, reason.")
def ingest(bag: str, mission_path: str, out: str, preset: str, sets: tuple[str, ...], as_json: bool) -> None:
    """Turn a recorded ROS 2 BAG into an engine log, open-loop.

    BAG is a rosbag2 folder (with metadata.yaml), or a single MCAP or SQLite3 file,
    whatever its name.
    """
    require("robot", "rosbags", why="reading ROS 2 bags")
    from corelnav.ingest import ingest_bag
    from corelnav.providers import build_gateway, models_info
    from engine.mission import load_mission
    from engine.policies.config import parse_set_options
    from engine.policies.presets import make_policy, prepare_mission

    mission = load_mission(mission_path)
    policy = make_policy(preset, parse_set_options(sets))
    mission = prepare_mission(mission, policy.config)
    notes: list[str] = []
    result = ingest_bag(bag, mission, out, policy, build_gateway(mission.models), models_info(mission.models), notes)
    for line in notes:  # what was assumed, on stderr: stdout stays one JSON object with --json
        click.echo(f"note: {line}", err=True)
    if as_json:
        click.echo(json.dumps({"log": out, "digest": result.digest, "ticks": result.ticks + 1, "last_tick": result.ticks, "events": result.events,
                               "reason": result.reason}, sort_keys=True))
        return
    click.echo(f"ingested {bag}: {ended_line(result.reason, result.ticks, result.events, input_name='the bag')}; log: {out}")
    click.echo(f"digest: {result.digest}")
