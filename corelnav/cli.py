"""The ``corelnav`` command line (the contract is in DESIGN.md).

Exit codes: 0 success; 1 a check failed (divergence, failed mission under --strict);
2 bad input — one line on stderr naming the file, the field and what was expected,
no traceback unless ``--debug``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from corelnav import choices
from corelnav.endings import ended_line
from corelnav.errors import CheckFailed, Group, UserError, interruptible
from corelnav.extras import require
from corelnav.viz.view_option import ViewTarget, view_option

if TYPE_CHECKING:
    from engine.mission import Mission

# Imports of the engine and the adapters are inside the commands: ``corelnav --help``
# loads none of them, and no command loads what only another needs (an optional extra
# above all; see corelnav/extras.py and tests/packaging). The same for the live viewer:
# ``--view`` is defined by corelnav.viz.view_option, corelnav.viz.live loads in ``run``.

# The first model pydantic builds makes it read the entry points of every installed
# distribution, looking for pydantic plugins (about 12 ms with torch and the rest
# installed, a twentieth of a first ``inspect``'s imports, issue 12); corelnav uses none.
# Set PYDANTIC_DISABLE_PLUGINS yourself (to anything, even empty) to have them loaded.
os.environ.setdefault("PYDANTIC_DISABLE_PLUGINS", "__all__")

def configure_logging(verbosity: int) -> None:
    """The ``corelnav.*`` loggers (runtime, robot bridge ...) to stderr in one format
    (``corelnav.logsetup``): now if ``logging`` is imported, else once it is.

    0: warnings only, 1 (``-v``): INFO, 2 or more (``-vv``): DEBUG.
    """
    from corelnav.deferred_imports import after_import

    def configure() -> None:
        from corelnav import logsetup

        logsetup.configure(verbosity)

    after_import("logging", configure)


def _print_version(ctx: click.Context, _param: click.Parameter, value: bool) -> None:
    """``--version``: the engine version, read only when asked (the lookup costs start-up time)."""
    if not value or ctx.resilient_parsing:
        return
    from engine.version import ENGINE_VERSION

    click.echo(f"corelnav {ENGINE_VERSION}")
    ctx.exit()


@click.group(cls=Group, name="corelnav", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--version", is_flag=True, expose_value=False, is_eager=True, callback=_print_version,
              help="Print the version (the installed package's) and exit.")
@click.option("--debug", is_flag=True, help="Show the traceback of an error, bad input included, instead of one line.")
@click.option("-v", "--verbose", count=True,
              help="Log to stderr: -v at INFO (mission start and end, the robot bridge), -vv at DEBUG.")
@click.pass_context
def main(ctx: click.Context, debug: bool, verbose: int) -> None:
    """CoRelNav: collaborative relational navigation, event-sourced and replayable.

    Exit codes: 0 success; 1 a check failed (a divergence, a failed mission under
    --strict); 2 bad input, with one line on stderr (--debug for a traceback).
    """
    from corelnav.deferred_imports import defer

    defer()  # before any command imports numpy: its unused submodules load only when used
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    configure_logging(verbose)


# --------------------------------------------------------------------------- helpers


def llm_options(f: Any) -> Any:
    """--llm-url / --llm-key-env / --llm-model: the user's LLM endpoint (see corelnav/providers.py)."""
    f = click.option("--llm-model", "llm_model", default=None, metavar="NAME",
                     help="LLM model name (else $CORELNAV_LLM_MODEL, the user config, the mission's or log's).")(f)
    f = click.option("--llm-key-env", "llm_key_env", default=None, metavar="VAR",
                     help="Name of the environment variable holding the LLM key (else $CORELNAV_LLM_KEY_ENV, "
                          "~/.config/corelnav/models.toml; never a log's).")(f)
    f = click.option("--llm-url", "llm_url", default=None, metavar="URL",
                     help="OpenAI-compatible /v1 endpoint of the LLM verifier/parser (else $CORELNAV_LLM_URL, "
                          "~/.config/corelnav/models.toml; for run the mission's; never a log's).")(f)
    return f


def _overrides(items: tuple[str, ...], protocol: str | None = None) -> dict[str, str]:
    """``--set`` items as dotted overrides; ``--protocol`` is ``tasks.protocol`` (it wins)."""
    from engine.policies.config import parse_set_options

    out = parse_set_options(items)
    if protocol is not None:
        out["tasks.protocol"] = protocol
    return out


def protocol_option(f: Any) -> Any:
    """--protocol: how the tasks reach the method (recorded in the log's policy config)."""
    return click.option("--protocol", "protocol", type=click.Choice(choices.PROTOCOLS), default=None,
                        help="pool: all tasks at once in one shared pool (CoRelNav); sequential: the next task only after the "
                             "previous one ended (the paper's protocol for external baselines). Default: the preset's.")(f)


def validate_tasks(mission: Mission, where: str) -> None:
    """Bad input before anything runs: unknown categories, an unparseable instruction."""
    from engine.vocabulary import CATEGORIES

    known = set(CATEGORIES)
    for t in mission.tasks:
        for cat in (t.target, *(c for cl in t.clauses for c in cl.supports)):
            if cat not in known:
                raise UserError(f"{where}: field 'tasks.{t.id}': unknown category '{cat}'")
    if not mission.tasks and mission.models.parser == "rules":
        from adapters.models.parser import ParseError, parse_instruction

        try:
            parse_instruction(mission.instruction)
        except ParseError as e:
            raise UserError(f"{where}: field 'instruction': {e}") from None


def _load_log(path: str, packed_arrays: bool = False) -> tuple[list[Any], Any]:
    """The events of the log at ``path`` and the reader's report, its start checked
    (``packed_arrays``: as ``read_log``'s, for a summary that never computes with an array)."""
    from engine.events.log import LogError, read_log
    from engine.events.types import MissionStarted

    events, report = read_log(path, packed_arrays=packed_arrays)
    if report.damage in ("newer", "unknown_type") and not events:
        raise LogError(f"{path}: written by a newer corelnav ({report.error}); upgrade corelnav to read it")
    if not events:
        raise LogError(f"{path}: no complete event could be read ({report.error or 'empty log'})")
    if not isinstance(events[0], MissionStarted):
        raise LogError(f"{path}: the first event is {type(events[0]).__name__}, expected MissionStarted")
    _check_started(events[0], path)
    return events, report


def _check_started(start: Any, path: str) -> None:
    """A log's ``MissionStarted`` holds a valid mission and policy config (else exit 2, once, here)."""
    from pydantic import ValidationError

    from engine.events.log import LogError
    from engine.mission import mission_from_dict
    from engine.policies.config import PolicyConfig

    mission_from_dict(start.mission, f"{path} (MissionStarted.mission)")
    try:
        PolicyConfig.model_validate(start.policy)
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(p) for p in err.get("loc", ()))
        raise LogError(f"{path}: field 'MissionStarted.policy{'.' + loc if loc else ''}': {err.get('msg', 'invalid')}") from None


def _mission_of(events: list[Any], path: str) -> Mission:
    from engine.mission import mission_from_dict

    return mission_from_dict(events[0].mission, f"{path} (MissionStarted.mission)")


def _check_sim(mission: Mission, where: str) -> None:
    """A simulator mission's world is valid and every robot starts on free floor (exit 2 otherwise)."""
    if mission.backend == "sim":
        from adapters.sim.world import check_mission_world

        check_mission_world(mission, where)


def _print_outcome(outcome: dict[str, Any]) -> None:
    score = outcome.get("score")
    for tid, t in sorted(outcome.get("tasks", {}).items()):
        line = f"  task {tid}: {t.get('status')}"
        if t.get("closed_by"):
            line += f" by {t['closed_by']} at tick {t['tick']} (instance {t['instance']})"
        if score and tid in score.get("tasks", {}):
            st = score["tasks"][tid]
            line += "  success" if st.get("success") else "  FAILED" + (f": {st['reason']}" if st.get("reason") else "")
        click.echo(line)
    if score:
        click.echo(f"  episode success: {score.get('success')}  SPL: {score.get('spl', 0.0):.3f}  tokens: {score.get('tokens', 0)}")
        for text in _quality_lines(score):
            click.echo(f"  {text}")


def _ratio_text(x: Any, digits: int = 2) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _quality_lines(score: dict[str, Any]) -> list[str]:
    """The score's verdict truth and association quality, one line each (where it has them)."""
    out = []
    v = score.get("verification")
    if v and v.get("judged"):
        out.append(f"verdicts vs truth: YES {v['yes_true']} right / {v['yes_false']} wrong, NO {v['no_true']} right / {v['no_false']} wrong, "
                   f"UNCERTAIN {v['uncertain']}" + (f", {v['unscored']} unscored" if v.get("unscored") else "")
                   + f"; precision {_ratio_text(v.get('precision'))}, false-positive rate {_ratio_text(v.get('false_positive_rate'))}")
    a = score.get("association")
    if a:
        out.append(f"association: {a['instances']} instances ({a['evaluated']} scored): precision {_ratio_text(a.get('precision'))}, "
                   f"recall {_ratio_text(a.get('recall'))} of {a['observed_objects']} objects seen, {a['duplicates']} duplicated objects")
    return out


# --------------------------------------------------------------------------- run


@main.command()
@click.argument("mission_path", metavar="MISSION")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Log file to write (.mcap). Default: runs/NAME-PRESET-sSEED.mcap.")
@click.option("--seed", type=int, default=None, help="Override the mission's seed.")
@click.option("--policy", "preset", type=click.Choice(choices.PRESETS), default="corelnav", show_default=True,
              help="Policy preset: the paper's method, a baseline or an ablation.")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Policy setting on top of the preset, e.g. joint.w_u=1.5 (repeatable).")
@protocol_option
@click.option("--ticks", type=int, default=None, help="Tick budget (at most the mission's).")
@click.option("--snapshot-every", "snapshot_every", type=click.IntRange(min=0), default=10, show_default=True,
              help="Write a state snapshot beside the log (LOG.snap/) every N ticks, so that `whatif` starts fast; 0: none.")
@click.option("--strict", is_flag=True, help="Exit 1 unless the mission succeeded.")
@click.option("--json", "as_json", is_flag=True,
              help="Print one JSON object: log, digest, ticks, reason, outcome.")
@view_option
@llm_options
@interruptible
def run(mission_path: str, out: str | None, seed: int | None, preset: str, sets: tuple[str, ...], protocol: str | None, ticks: int | None,
        snapshot_every: int, strict: bool, as_json: bool, view: ViewTarget | None, llm_url: str | None, llm_key_env: str | None, llm_model: str | None) -> None:
    """Run MISSION live (simulator by default) and record its log."""
    from corelnav.backends import make_adapter
    from corelnav.providers import build_gateway, llm_for_run, models_info
    from corelnav.viz.live import watch
    from engine.mission import load_mission
    from engine.outputs import check_output, safe_stem
    from engine.policies.presets import make_policy, prepare_mission
    from engine.runtime import run_mission
    from engine.snapshots import SnapshotStore, snapshot_dir

    mission = load_mission(mission_path)
    if mission.backend == "robot":
        raise UserError(f"{mission_path}: field 'backend': 'robot' missions run on robots; use `corelnav live {mission_path}` "
                        "(run drives the simulator)")
    validate_tasks(mission, mission_path)
    if out is not None:
        check_output(out, [mission_path])  # before the adapter starts: nothing to undo
    if seed is not None:
        mission = mission.model_copy(update={"seed": seed})
    policy = make_policy(preset, _overrides(sets, protocol))
    mission = prepare_mission(mission, policy.config)
    _check_sim(mission, mission_path)
    if ticks is not None and ticks < 1:
        raise UserError(f"--ticks: expected a positive number, got {ticks}")
    out_path = out or str(Path("runs") / f"{safe_stem(mission.name)}-{preset}-s{mission.seed}.mcap")
    # the mission file is the user's: it may name the LLM endpoint; options, environment and
    # ~/.config/corelnav/models.toml override it; the log names the one used, password masked
    mission, llm = llm_for_run(mission, llm_url, llm_key_env, llm_model)
    gateway = build_gateway(mission.models, llm=llm)  # before the adapter: a bad key is bad input, nothing to undo
    adapter = make_adapter(mission)
    store = SnapshotStore(snapshot_dir(out_path)) if snapshot_every > 0 else None
    with watch(view) as viewer:  # --view: a listener on the recorded events, closed however the run ends
        result = run_mission(mission, adapter, policy, gateway, out=out_path, ticks=ticks, models_info=models_info(mission.models),
                             listeners=viewer.listeners, on_tick=viewer.on_tick, inputs=[mission_path], snapshots=store,
                             snapshot_every=snapshot_every)
    score = result.outcome.get("score") or {}
    if as_json:
        click.echo(json.dumps({"log": out_path, "digest": result.digest, "ticks": result.ticks + 1, "last_tick": result.ticks,
                               "reason": result.reason, "outcome": result.outcome}, sort_keys=True))
    else:
        click.echo(f"mission {mission.name}: {ended_line(result.reason, result.ticks, result.events)}")
        _print_outcome(result.outcome)
        click.echo(f"log: {out_path}")
        click.echo(f"digest: {result.digest}")
    if strict:
        ok = score.get("success") if score else all(t["status"] == "closed" for t in result.outcome["tasks"].values())
        if not ok:
            raise CheckFailed(f"mission {mission.name} did not succeed")


# --------------------------------------------------------------------------- inspect


def _handed_over() -> int | None:
    """The exit code of this command run by a ``corelnav serve`` (``corelnav/resident.py``), or
    None where no server of this user and this code answers (the command then runs here)."""
    from corelnav import resident

    root = click.get_current_context().find_root().command
    return resident.hand_over(root.invoked_args) if isinstance(root, Group) else None


def log_summary(path: str, instances: bool = False, rescore: bool = False) -> dict[str, Any]:
    """What ``inspect`` prints; ``instances``: also fold the log and tell, for every instance
    a task's timeline names, what it is made of and why (association provenance);
    ``rescore``: score a simulated run with this code's scorer instead of reading the
    score its ``MissionEnded`` recorded (``outcome["rescored"]`` says so)."""
    from engine.diff import task_timeline
    from engine.events.log import log_digest
    from engine.events.types import (
        GoalStatusReported,
        MissionEnded,
        MissionStarted,
        ObservationRejected,
    )

    # read with packed arrays (a log this version wrote: no numpy) unless it is folded for
    # sure; a log that did not end is folded too, its arrays unpacked first
    events, report = _load_log(path, packed_arrays=not (instances or rescore))
    start: MissionStarted = events[0]
    end = events[-1] if isinstance(events[-1], MissionEnded) else None
    state = None
    if end is None or instances or rescore:  # folded once, if at all (the reducers are imported only then)
        from engine.events.log import unpacked
        from engine.reducers import fold

        events = [unpacked(e) for e in events]
        state = fold(events)
    if end is not None:
        outcome = dict(end.outcome)
    else:
        from engine.runtime import engine_outcome

        assert state is not None
        outcome = engine_outcome(state)
    if end is None or rescore:
        assert state is not None
        mission = _mission_of(events, path)
        if mission.backend == "sim" and mission.ground_truth is not None:
            from adapters.sim.metrics import score

            outcome["score"] = score(mission, events, state=state)
            if end is not None:
                outcome["rescored"] = True
    counts = Counter(type(e).__name__ for e in events)
    rejected: dict[str, dict[str, Any]] = {}
    for e in events:
        if isinstance(e, ObservationRejected):
            r = rejected.setdefault(e.robot, {"count": 0, "first": None})
            r["count"] += 1
            if r["first"] is None:
                r["first"] = {"tick": e.tick, "stream": e.stream, "reason": e.reason, "where": e.where}
    goals: dict[str, Counter[str]] = {}
    for e in events:
        if isinstance(e, GoalStatusReported):  # what the robots' navigation stacks said of their goals
            goals.setdefault(e.robot, Counter())[e.status + (" (superseded)" if e.superseded and e.status == "aborted" else "")] += 1
    timelines = task_timeline(events, outcome.get("score") if isinstance(outcome.get("score"), dict) else None)
    return {
        # a planner model's frontier assignments (co-navgpt): asked, applied, and why robots fell back
        **({"planner": planner} if (planner := _planner_summary(events)) is not None else {}),
        "log": path,
        "mission": start.mission.get("name"),
        "preset": start.preset,
        "seed": start.seed,
        "engine_version": start.engine_version,
        "events": len(events),
        "ticks": max(e.tick for e in events) + 1,  # ticks 0..last
        "last_tick": max(e.tick for e in events),
        "digest": log_digest(events),
        "ended": end.reason if end is not None else None,
        "outcome": outcome,
        "truncated": report.truncated,
        "recovered_events": report.events if report.recovered else 0,
        "bytes_discarded": report.bytes_discarded,
        "read_error": report.error,
        "damage": report.damage,
        "integrity": report.integrity,
        "event_types": dict(sorted(counts.items())),
        # messages the adapter refused, per robot: how many, and the first one's reason
        "rejected_observations": dict(sorted(rejected.items())),
        "goal_reports": {r: dict(sorted(c.items())) for r, c in sorted(goals.items())},
        "timelines": timelines,
        **({"instances": _stories(state, timelines)} if state is not None and instances else {}),
    }


@main.command()
@click.argument("log")
@click.option("--json", "as_json", is_flag=True,
              help="Print one JSON object: events, ticks, digest, outcome, truncated, recovered_events, timelines ...")
@click.option("--timeline", is_flag=True, help="Per task: candidates, verdicts with the gate's reasons, assignment, closing.")
@click.option("--rescore", is_flag=True,
              help="Score a simulated run with this version's scorer, not the score recorded when it ended.")
def inspect(log: str, as_json: bool, timeline: bool, rescore: bool) -> None:
    """Summarize LOG: events, ticks, digest, outcome, truncation."""
    from corelnav import summary_cache

    # an intact log inspected before by this code is summarized from the user's cache,
    # keyed by the file's bytes: nothing decoded, numpy and pydantic never imported
    key = summary_cache.key_of(log, timeline=timeline, rescore=rescore)
    cached = summary_cache.load(key) if key is not None else None
    if cached is not None:
        info = {**cached, "log": log}
    else:
        if (handed := _handed_over()) is not None:  # a `corelnav serve` of this user and this code summarized it (and cached it)
            sys.exit(handed)
        info = log_summary(log, instances=timeline, rescore=rescore)
        if key is not None:
            summary_cache.store(key, info)
    if as_json:
        click.echo(json.dumps(info, sort_keys=True, default=str))
        return
    click.echo(f"{info['log']}: mission {info['mission']} · policy {info['preset']} · seed {info['seed']}")
    click.echo(f"  {info['events']} events over {info['ticks']} ticks; ended: {info['ended'] or 'no (log cut off)'}")
    if info["truncated"]:
        click.echo(f"  truncated ({info['damage']}): recovered {info['recovered_events']} events, {info['bytes_discarded']} bytes lost")
    for problem in info["integrity"]:
        click.echo(f"  integrity: {problem}")
    for robot, r in info["rejected_observations"].items():
        f = r["first"]
        where = f" ({f['where']})" if f["where"] else ""
        click.echo(f"  {robot}: {r['count']} message(s) refused; first at tick {f['tick']}{where}: {f['reason']}")
    for robot, c in info["goal_reports"].items():
        click.echo(f"  {robot}: navigation stack said " + ", ".join(f"{k} {n}" for k, n in c.items()))
    _print_outcome(info["outcome"])
    _print_planner(info.get("planner"))
    if info["outcome"].get("rescored"):
        click.echo("  (scored by this version's scorer, not the one that recorded the log)")
    click.echo(f"  digest: {info['digest']}")
    if timeline:
        _print_timelines(info["timelines"], info["outcome"].get("score"))
        _print_instances(info.get("instances") or {})


def _planner_summary(events: list[Any]) -> dict[str, Any] | None:
    """``assign_frontiers`` traffic of a log: requests, failed answers, answers applied, and
    per robot the fallbacks to its nearest frontier by reason (None: no planner was asked)."""
    from engine.events.types import ModelRequested, ModelResponded, PlannerAnswerApplied

    asked = sum(1 for e in events if isinstance(e, ModelRequested) and e.kind == "assign_frontiers")
    if not asked:
        return None
    answers = [e for e in events if isinstance(e, ModelResponded) and e.kind == "assign_frontiers"]
    applied = [e for e in events if isinstance(e, PlannerAnswerApplied)]
    fallbacks: dict[str, Counter[str]] = {}
    for a in applied:
        for robot, why in a.fallbacks.items():
            fallbacks.setdefault(robot, Counter())[why] += 1
    return {"requests": asked, "failed_answers": sum(1 for a in answers if not a.ok), "applied": len(applied),
            "fallbacks": {r: dict(sorted(v.items())) for r, v in sorted(fallbacks.items())}}


def _print_planner(planner: dict[str, Any] | None) -> None:
    if planner is None:
        return
    n = sum(sum(v.values()) for v in planner["fallbacks"].values())
    click.echo(f"  planner: {planner['requests']} requests, {planner['failed_answers']} failed answers, {planner['applied']} applied; "
               f"{n} robot goal(s) fell back to the nearest frontier")
    for robot, reasons in planner["fallbacks"].items():
        for why, count in reasons.items():
            click.echo(f"    {robot} ×{count}: {why}")


def _stories(state: Any, timelines: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Provenance of every instance a timeline names (merged-away ids: their survivor's).

    Robots that shared nothing (``state.views``) each named instances of their own view:
    a story is then keyed ``<id>@<robot>``, one per view that holds the id.
    """
    from engine.diff import instance_story

    out: dict[str, Any] = {}
    wanted = sorted({int(st["instance"]) for steps in timelines.values() for st in steps if st.get("instance") is not None})
    places = [(f"@{v.view_of}", v) for v in state.views] or [("", state)]
    for iid in wanted:
        for suffix, s in places:
            if state.views and not (any(h.target_id == iid for h in s.hypotheses) or any(t.instance == iid for t in s.tasks)):
                continue  # another robot named this id, of its own view
            inst = s.instances.get(iid) or next((i for i in s.instances.values() if iid in i.merged), None)
            if inst is not None:
                out[f"{iid}{suffix}"] = instance_story(inst)
    return out


def _print_instances(stories: dict[str, Any]) -> None:
    """Why observations became one instance: each track it absorbed, and how it joined."""
    if not stories:
        return
    click.echo("  instances named above (what the association made of the detections):")
    for key in sorted(stories, key=lambda k: (int(k.split("@")[0]), k)):
        s = stories[key]
        iid, _, view = key.partition("@")
        alias = f" (now #{s['id']})" if str(s["id"]) != iid else ""
        alias += f" in {view}'s own view" if view else ""
        votes = ", ".join(f"{c} {w:.1f}" for c, w in sorted(s["votes"].items(), key=lambda kv: -kv[1]))
        click.echo(f"    #{key}{alias} {s['category']} (votes: {votes})")
        tracks = "; ".join(f"{t['robot']} id {t['local_id']} (ticks {t['first_tick']}-{t['last_tick']})" for t in s["sources"])
        click.echo(f"      tracks: {tracks}")
        for w in s["why"]:
            who = "engine" if w["robot"] == "engine" else f"{w['robot']} id {w['local_id']}"
            click.echo(f"      @{w['tick']:>4} {who}: {w['how']}")
        if s["merged"]:
            click.echo(f"      merged from: {', '.join('#' + str(m) for m in s['merged'])}")


def _print_timelines(timelines: dict[str, list[dict[str, Any]]], score: dict[str, Any] | None = None) -> None:
    """Per task, every proposal, verdict (with the gate's reason and clause bindings), assignment and closing.

    With the score: each verdict says whether its target was a right one, the scored closing
    says success or why it failed, and a task never closed says why at its end.
    """
    scored = (score or {}).get("tasks") or {}
    for task in sorted(set(timelines) | {t for t, v in scored.items() if v.get("reason")}):
        steps = timelines.get(task, [])
        click.echo(f"  task {task}:")
        for st in steps:
            line = f"    @{st['tick']:>4} {st['what']:<9} #{st['instance']}"
            if st["what"] == "candidate":
                line += f" from node {st['node']}"
            elif st["what"] == "verdict":
                where = ("aggregated over nodes " if st["aggregated"] else "at node ") + ",".join(str(n) for n in st["nodes"])
                line += f" {st['answer']:<9} gate={'pass' if st['gate'] else 'fail'} ({st['why']}) {where}"
                if st.get("correct") is not None:
                    truth = "right" if st["correct"] else "wrong"
                    line += f"  [truth: {truth} target" + (f", world #{st['object']}]" if st.get("object") is not None else ", no world object]")
                for c in st["clauses"]:
                    line += f"\n{'':22}{c.get('rho')}: {c.get('verdict')} supports {c.get('support_ids')}"
            else:
                line += f" robot {st['robot']}"
                if st["what"] == "closed" and "success" in st:
                    line += "  success" if st["success"] else "  FAILED" + (f": {st['reason']}" if st.get("reason") else "")
            click.echo(line)
        if not any(st["what"] == "closed" for st in steps) and scored.get(task, {}).get("reason"):
            click.echo(f"    {'':>5} {'FAILED':<9} {scored[task]['reason']}")


# --------------------------------------------------------------------------- replay


@main.command()
@click.argument("log")
@click.option("--check", is_flag=True, help="Re-run the policy at every decision and compare; exit 1 on the first difference.")
@click.option("--json", "as_json", is_flag=True,
              help="Print one JSON object: divergence (null or tick, event, expected, actual), digest, state_hash ...")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="With --check: replay with an altered policy setting (repeatable).")
@click.option("--policy", "preset", type=click.Choice(choices.PRESETS), default=None,
              help="With --check: replay with another preset (expect a divergence). Default: the logged one.")
def replay(log: str, check: bool, as_json: bool, sets: tuple[str, ...], preset: str | None) -> None:
    """Fold LOG; with --check, report the first decision that differs."""
    from engine.events.log import log_digest
    from engine.hashing import state_hash
    from engine.policies.config import apply_overrides
    from engine.policies.presets import make_policy, policy_from_log
    from engine.replay import replay as run_replay
    from engine.whatif import fork_info

    t0 = time.perf_counter()
    events, report = _load_log(log)
    decode_s = time.perf_counter() - t0
    if report.damage in ("newer", "unknown_type"):
        raise UserError(f"{log}: written by a newer corelnav ({report.error}); upgrade corelnav to replay it")
    start = events[0]
    policy = None
    if check:
        if preset is not None:
            policy = make_policy(preset, _overrides(sets))
        else:
            policy = policy_from_log(start.preset, start.policy)
            if sets:
                policy = type(policy)(policy.preset, apply_overrides(policy.config, _overrides(sets)))
    parent, fork_tick = None, 0
    fork = fork_info(report.metadata)
    if check and fork is not None and preset is None and not sets:
        parent = policy_from_log(fork["parent_preset"], fork["parent_policy"])
        fork_tick = fork["from_tick"]
    result = run_replay(events, policy, parent_policy=parent, fork_tick=fork_tick)
    info = {
        "log": log,
        "digest": log_digest(events),
        "divergence": result.divergence.to_dict() if result.divergence else None,
        "decisions_checked": result.decisions_checked,
        "state_hash": state_hash(result.state),
        "events": len(events),
        "truncated": report.truncated,
        "damage": report.damage,
        "integrity": report.integrity,
        "fork": {"parent_digest": fork["parent_digest"], "from_tick": fork["from_tick"]} if fork else None,
        # where the time went (wall seconds): reading and decoding the log, folding it
        # through the reducers, and the policy re-deciding every round (--check)
        "time_s": {"decode": round(decode_s, 3), "fold": round(result.fold_s, 3), "policy": round(result.policy_s, 3)},
    }
    if as_json:
        click.echo(json.dumps(info, sort_keys=True, default=str))
    else:
        click.echo(f"{log}: {len(events)} events folded; digest {info['digest']}")
        if report.damage != "none":
            click.echo(f"  the log is {report.damage}: {report.bytes_discarded} bytes unread ({report.error})")
        for problem in report.integrity:
            click.echo(f"  integrity: {problem}")
        if check:
            if result.divergence is None:
                qualifier = "" if report.intact else " of what could be read"
                click.echo(f"  no divergence in {result.decisions_checked} decision rounds{qualifier}")
            else:
                d = result.divergence
                click.echo(f"  DIVERGENCE at tick {d.tick}, event seq {d.seq} ({d.event})")
                click.echo(f"    recorded: {_clip(d.expected)}")
                click.echo(f"    now:      {_clip(d.actual)}")
        ts = info["time_s"]
        click.echo(f"  time: decode {ts['decode']:.2f} s, fold {ts['fold']:.2f} s" + (f", policy {ts['policy']:.2f} s" if check else ""))
    # exit 1: the check failed — a divergence, or a log that cannot be vouched for (cut,
    # corrupt, events missing, duplicated or out of order)
    if check and (result.divergence is not None or not report.intact):
        sys.exit(1)


# --------------------------------------------------------------------------- whatif / diff


def _outcome_rows(outcome: dict[str, Any]) -> dict[str, str]:
    score = outcome.get("score") or {}
    rows: dict[str, str] = {}
    for tid, t in sorted(outcome.get("tasks", {}).items()):
        cell = str(t.get("status"))
        if t.get("closed_by"):
            cell += f" by {t['closed_by']} @{t['tick']} (#{t['instance']})"
        if tid in score.get("tasks", {}):
            cell += " ok" if score["tasks"][tid].get("success") else " FAIL"
        rows[tid] = cell
    if score:
        rows["episode"] = f"success={score.get('success')} SPL={score.get('spl', 0.0):.3f}"
    return rows


def _side_by_side(name_a: str, a: dict[str, Any], name_b: str, b: dict[str, Any]) -> None:
    ra, rb = _outcome_rows(a), _outcome_rows(b)
    width = max([len(name_a), *[len(v) for v in ra.values()]] or [10]) + 2
    click.echo(f"  {'':8} {name_a:<{width}} {name_b}")
    for key in sorted(set(ra) | set(rb)):
        click.echo(f"  {key:8} {ra.get(key, '-'):<{width}} {rb.get(key, '-')}")


def _print_difference(diff: Any) -> None:
    if diff is None:
        click.echo("  no decision differs")
        return
    click.echo(f"  first differing decision #{diff.index}: tick {diff.tick_a} {diff.event_a}  vs  tick {diff.tick_b} {diff.event_b}")
    click.echo(f"    A: {_clip(diff.a)}")
    click.echo(f"    B: {_clip(diff.b)}")


def _clip(text: Any, n: int = 400) -> str:
    s = str(text)
    return s if len(s) <= n else s[:n] + f"… ({len(s)} chars; --json for all)"


def _replays_parent(events: list[Any], policy: Any) -> bool:
    """The fork is the parent run again (its policy, a complete log): every answer is in the log."""
    from engine.events.types import MissionEnded
    from engine.policies.presets import policy_from_log

    start, end = events[0], events[-1]
    if not isinstance(end, MissionEnded) or end.reason not in ("tasks_closed", "budget"):
        return False
    logged = policy_from_log(start.preset, start.policy)
    return bool(policy.preset == logged.preset and policy.config.model_dump(mode="json") == logged.config.model_dump(mode="json"))


@main.command()
@click.argument("log")
@click.option("--from-tick", "from_tick", type=int, required=True, help="Fork at this tick (the parent's observations of it are kept).")
@click.option("--policy", "preset", type=click.Choice(choices.PRESETS), default=None,
              help="Preset of the fork. Default: the logged one.")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE", help="Policy setting of the fork (repeatable).")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Log of the fork to write (.mcap).")
@click.option("--ticks", type=click.IntRange(min=0), default=None, help="Continue at most this many ticks after --from-tick.")
@click.option("--json", "as_json", is_flag=True,
              help="Print one JSON object: log, digest, parent_digest, outcome, parent_outcome, first_difference, timing ...")
@llm_options
@interruptible
def whatif(log: str, from_tick: int, preset: str | None, sets: tuple[str, ...], out: str, ticks: int | None, as_json: bool,
           llm_url: str | None, llm_key_env: str | None, llm_model: str | None) -> None:
    """Fork LOG at --from-tick and continue closed-loop with another policy.

    The fork starts from the newest snapshot beside LOG (LOG.snap/, written by `run`)
    at or before --from-tick. New LLM requests go to the endpoint the user configures
    (--llm-url, $CORELNAV_LLM_URL, ~/.config/corelnav/models.toml), never to one the log names.
    """
    began = time.perf_counter()
    from corelnav import resident

    if (handed := _handed_over()) is not None:  # a `corelnav serve` of this user and this code ran it
        sys.exit(handed)
    from corelnav.backends import make_adapter
    from corelnav.providers import build_gateway, llm_for_log, llm_roles, models_info, with_llm
    from engine.diff import first_difference, outcome_of
    from engine.events.log import digest_of
    from engine.events.rawlog import RawLogUnavailable, read_raw
    from engine.policies.config import apply_overrides
    from engine.policies.presets import make_policy, policy_from_log
    from engine.snapshots import SnapshotStore, snapshot_dir
    from engine.whatif import ForkError, ForkTiming
    from engine.whatif import whatif as run_whatif

    if from_tick < 0:
        raise UserError(f"--from-tick: expected a tick of the log (0 or more), got {from_tick}")
    raw = _open_raw(log)
    start = raw.event(0)
    mission = _mission_of([start], log)
    _check_sim(mission, f"{log} (MissionStarted.mission)")
    if preset is None:
        policy = policy_from_log(start.preset, start.policy)
        if sets:
            policy = type(policy)(policy.preset, apply_overrides(policy.config, _overrides(sets)))
    else:
        policy = make_policy(preset, _overrides(sets))
    recorded = raw.recorded_answers()  # each decoded when the fork is served it
    # endpoints and key variables never from the log: the user's, or none
    llm = llm_for_log(mission.models, llm_url, llm_key_env, llm_model)
    gateway = build_gateway(mission.models, mode="whatif", recorded=recorded, llm=llm)
    # what the fork's MissionStarted says of its models: the user's endpoint, else the parent's record
    info = models_info(with_llm(mission.models, llm)) if llm is not None else None
    store = SnapshotStore(snapshot_dir(log))
    parent_digest = digest_of(store.digests(raw))
    timing = ForkTiming()
    first: dict[str, float] = {}

    def on_tick(_state: Any) -> None:  # the first call comes right after the fork's first decision
        if not first:
            first.update(first_decision_s=time.perf_counter() - began, first_decision_unix=time.time())

    try:
        if llm is None and llm_roles(mission.models) and not _replays_parent([start, raw.event(len(raw.messages) - 1)], policy):
            # a dry run (no log written) finds whether the fork needs an answer the parent
            # lacks: if so, ModelConfigError (exit 2, naming the model kind) before any output
            from engine.outputs import check_output

            check_output(out, [log])
            dry = build_gateway(mission.models, mode="whatif", recorded=recorded, llm=None)
            run_whatif(raw, from_tick, policy, make_adapter, dry, None, parent_path=log, models_info=info,
                       snapshots=store, parent_digest=parent_digest, ticks=ticks, mission=mission)
        result = run_whatif(raw, from_tick, policy, make_adapter, gateway, out, parent_path=log, models_info=info,
                            snapshots=store, parent_digest=parent_digest, ticks=ticks, on_tick=on_tick, timing=timing,
                            mission=mission)
    except ForkError as e:
        raise UserError(f"{log}: {e}") from None
    except RawLogUnavailable as e:  # a message of the parent that does not decode
        raise UserError(f"{log}: {e}") from None
    fork_raw = read_raw(out)
    decided = _decision_types()
    diff = first_difference(raw.where(decided), fork_raw.where(decided))
    parent_outcome = outcome_of([raw.event(len(raw.messages) - 1)])
    if as_json:
        click.echo(json.dumps({"log": out, "digest": result.digest, "parent_digest": parent_digest, "outcome": result.outcome,
                               "parent_outcome": parent_outcome, "first_difference": diff.to_dict() if diff else None,
                               "served_from_log": gateway.served_from_log, "model_calls": gateway.calls,
                               "timing": {**timing.to_dict(), **first, "total_s": round(time.perf_counter() - began, 4),
                                          "resident": resident.SERVING}},
                              sort_keys=True, default=str))
        return
    click.echo(f"fork of {log} at tick {from_tick} with policy {policy.preset}: {ended_line(result.reason, result.ticks, result.events)}")
    _side_by_side("parent", parent_outcome, "fork", result.outcome)
    _print_difference(diff)
    click.echo(f"  model answers: {gateway.served_from_log} from the parent log, {gateway.calls} new calls")
    where = f"the snapshot at tick {timing.snapshot_tick}" if timing.snapshot_tick is not None else "tick 0 (no snapshot)"
    click.echo(f"  started from {where}: {timing.folded_events} events folded, {timing.resimulated_ticks} ticks re-simulated, "
               f"first decision {first.get('first_decision_s', 0.0):.2f} s after the command began")
    click.echo(f"log: {out}")
    click.echo(f"digest: {result.digest}")


@main.command()
@click.option("--socket", "socket_file", type=click.Path(dir_okay=False), default=None,
              help="Unix socket to listen on (else $CORELNAV_SERVE_SOCKET, else serve.sock in ~/.cache/corelnav).")
@click.option("--idle-timeout", "idle_timeout", type=click.FloatRange(min=0), default=1800.0, show_default=True,
              help="Exit after this many seconds without a request (0: never).")
def serve(socket_file: str | None, idle_timeout: float) -> None:
    """Keep a corelnav loaded to run `whatif` forks: a fork from another shell is handed here.

    The modules and event models a fork needs are loaded once, so a `corelnav whatif` of
    this user that finds this server (same socket, same corelnav code) reaches its first
    decision in a fraction of a second; it runs with the client's arguments, working
    directory and environment, and gives the same fork. An `inspect` of a log not yet
    summarized is handed here too. Ctrl-C stops the server when idle.
    """
    from corelnav import resident

    path = Path(socket_file) if socket_file else resident.socket_path()
    try:
        why = resident.serve(path, idle_timeout, note=lambda line: click.echo(f"corelnav serve: {line}", err=True))
    except resident.ServeError as e:
        raise UserError(str(e)) from None
    click.echo(f"corelnav serve: stopped ({why})", err=True)


def _decision_types() -> list[str]:
    from engine.events.types import EVENT_BY_NAME

    return [n for n, cls in EVENT_BY_NAME.items() if cls.DECISION]


def _open_raw(path: str) -> Any:
    """The log's messages as stored (``engine.events.rawlog``); a damaged file through ``read_log``."""
    from engine.events.log import LogError
    from engine.events.rawlog import RawLog, RawLogUnavailable, read_raw
    from engine.events.types import MissionStarted

    try:
        raw = read_raw(path)
        start = raw.event(0) if raw.messages else None
        if not isinstance(start, MissionStarted):
            raise RawLogUnavailable("no MissionStarted first")
    except (RawLogUnavailable, LogError, ValueError):
        events, _report = _load_log(path)  # the one clear line for a file that is not a log
        return RawLog.from_events(path, events)
    _check_started(start, path)
    return raw


@main.command()
@click.argument("log_a")
@click.argument("log_b")
@click.option("--json", "as_json", is_flag=True,
              help="Print one JSON object: digest_a, digest_b, outcome_a, outcome_b, first_difference, timelines.")
def diff(log_a: str, log_b: str, as_json: bool) -> None:
    """Compare two logs: outcomes, first differing decision, per-task timelines."""
    from engine.diff import first_difference, outcome_of, task_timeline
    from engine.events.log import log_digest

    a, _ = _load_log(log_a)
    b, _ = _load_log(log_b)
    d = first_difference(a, b)
    ta, tb = task_timeline(a), task_timeline(b)
    if as_json:
        click.echo(json.dumps({"a": log_a, "b": log_b, "digest_a": log_digest(a), "digest_b": log_digest(b), "outcome_a": outcome_of(a),
                               "outcome_b": outcome_of(b), "first_difference": d.to_dict() if d else None,
                               "timelines": {"a": ta, "b": tb}}, sort_keys=True, default=str))
        return
    same = log_digest(a) == log_digest(b)
    click.echo(f"A: {log_a}\nB: {log_b}\n  {'identical runs (same digest)' if same else 'different runs'}")
    _side_by_side("A", outcome_of(a), "B", outcome_of(b))
    _print_difference(d)
    for task in sorted(set(ta) | set(tb)):
        click.echo(f"  timeline {task}:")
        for side, tl in (("A", ta.get(task, [])), ("B", tb.get(task, []))):
            steps = ", ".join(f"@{s['tick']} {s['what']} #{s['instance']}" + (f" {s['answer']}" if "answer" in s else "") for s in tl[:12])
            click.echo(f"    {side}: {steps or '-'}{' …' if len(tl) > 12 else ''}")


# --------------------------------------------------------------------------- episodes


@main.command()
@click.option("--suite", required=True, type=click.Choice(choices.SUITES), help="Benchmark suite (the paper's Sec. IV-A settings).")
@click.option("--episodes", "n", type=click.IntRange(1, 100000), default=10, show_default=True, help="How many missions.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the first episode's world; the rest follow from it.")
@click.option("--robots", type=click.IntRange(1, 4), default=None, help="Team size, 1 to 4 (default: the suite's).")
@click.option("--embedder", type=click.Choice(choices.EMBEDDERS), default=None,
              help="Text embedder of the missions (default minilm; hash needs no extra).")
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False), help="Directory for the mission files.")
@click.option("--stats", is_flag=True,
              help="Print how hard the episodes are (house sizes, geodesic distances, goals) and, from the results store, "
                   "each method's SR and mean ticks used on them and the SR spread between methods.")
@click.option("--db", default=None, help="Results store read by --stats (default sqlite:///runs/results.db).")
def episodes(suite: str, n: int, seed: int, robots: int | None, embedder: str | None, out_dir: str | None, stats: bool,
             db: str | None) -> None:
    """Write N generated mission files of a suite to a directory, or report how hard they are (--stats)."""
    from adapters.sim.episodes import generate_suite
    from engine.mission import save_mission

    if out_dir is None and not stats:
        raise UserError("episodes: give --out DIRECTORY for the mission files, or --stats for the difficulty report")
    missions = generate_suite(suite, n, seed, n_robots=robots)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        for m in missions:
            if embedder is not None:
                m = m.model_copy(update={"models": m.models.model_copy(update={"embedder": embedder})})
            save_mission(m, out / f"{m.name}.json")
        click.echo(f"wrote {n} {suite} missions to {out}")
    if stats:
        from corelnav.bench import difficulty
        from corelnav.bench.runner import code_version
        from corelnav.bench.store import load_episodes, open_store, parse_url, sqlite_path

        url = db if db is not None else "sqlite:///runs/results.db"
        path = sqlite_path(parse_url(url))
        stored = load_episodes(open_store(url, create=False), suite) if path is None or path.exists() else []
        team = [e for e in stored if robots is None or int(e["n_robots"]) == robots]
        click.echo(difficulty.to_markdown(difficulty.suite_stats(missions), difficulty.method_stats(difficulty.latest(team, seed, n, code_version()))), nl=False)


# --------------------------------------------------------------------------- bench / report


def _int_list(text: str, what: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"{what}: expected comma-separated integers, got '{text}'") from None


def _method_list(text: str) -> list[str]:
    """--methods as presets, each once, in order; none or an unknown one is exit 2."""
    names = list(dict.fromkeys(m.strip() for m in text.split(",") if m.strip()))
    if not names:
        raise UserError(f"--methods: expected at least one preset (some of: {', '.join(choices.PRESETS)}), got '{text}'")
    for m in names:
        if m not in choices.PRESETS:
            raise UserError(f"--methods: unknown preset '{m}' (expected some of: {', '.join(choices.PRESETS)})")
    return names


@main.command()
@click.option("--suite", required=True, type=click.Choice(choices.SUITES), help="Benchmark suite of the generated episodes.")
@click.option("--methods", required=True, metavar="A,B,...",
              help=f"Comma-separated presets ({', '.join(choices.PRESETS)}); the first is the reference for the CIs.")
@click.option("--episodes", "n", type=click.IntRange(1, 100000), required=True, help="Episodes per method (and per team size).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the first episode.")
@click.option("--workers", type=click.IntRange(1, 512), default=None, help="Parallel episodes (default: one per core).")
@click.option("--executor", type=click.Choice(["local", "dask"]), default="local", show_default=True,
              help="local: a process pool; dask: a Dask cluster (the bench extra's distributed).")
@click.option("--scheduler", default=None, help="Dask scheduler address (tcp://host:port); default a LocalCluster on 127.0.0.1.")
@click.option("--db", "db", default=None, help="SQLAlchemy URL of the results store (default sqlite:///runs/results.db).")
@click.option("--json", "json_path", default=None, type=click.Path(dir_okay=False),
              help="Write a JSON file: per row (method and config) the paper's figures, per episode its outcome, "
                   "and a summary of how many episodes ran, were resumed and failed.")
@click.option("--md", "md_path", default=None, type=click.Path(dir_okay=False), help="Write the tables as Markdown.")
@click.option("--logs", "logs_dir", default="runs/logs", show_default=True, type=click.Path(file_okay=False),
              help="Keep every episode's log here.")
@click.option("--robots", "robots", default=None, help="Team sizes, e.g. 1,2,3,4 (a sweep).")
@click.option("--ticks", type=click.IntRange(min=1), default=None, help="Tick budget per episode (default the mission's 600).")
@click.option("--embedder", type=click.Choice(choices.EMBEDDERS), default=None,
              help="Text embedder of every episode (default minilm, the sim extra; hash needs none).")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Policy setting applied to every method (repeatable); noise.KEY=VALUE sets one knob of the detector model.")
@click.option("--noise", "noise", type=click.Choice(["oracle", "realistic", "harsh"]), default=None,
              help="Detector model of every episode (adapters/perception.py): perfect masks, or realistic or harsh detections.")
@click.option("--oracle-tasks", is_flag=True, default=False,
              help="Hand the engine each episode's structured tasks; by default it gets the instruction and parses it.")
@click.option("--parser", type=click.Choice(["rules", "llm"]), default=None,
              help="Parser of the instruction (models.parser; default the rule parser). llm: the generated episodes' endpoint, "
                   "http://127.0.0.1:8000/v1 (a local OpenAI-compatible server); a bench does not apply --llm-url settings yet.")
@protocol_option
@interruptible
def bench(suite: str, methods: str, n: int, seed: int, workers: int | None, executor: str, scheduler: str | None, db: str | None,
          json_path: str | None, md_path: str | None, logs_dir: str, robots: str | None, ticks: int | None, embedder: str | None,
          sets: tuple[str, ...], noise: str | None, oracle_tasks: bool, parser: str | None, protocol: str | None) -> None:
    """Run every method on the same episodes and print the paper's tables.

    The engine gets each episode's instruction and parses it (the tables' Parsed column:
    episodes whose parsed tasks equal the ground truth); --oracle-tasks hands it the
    structured tasks instead. An episode already stored under the same key (episode, method config, tick budget,
    code version) is resumed, not rerun. Exit 1 when none of the episodes ran.
    """
    import os

    names = _method_list(methods)
    if scheduler is not None and executor != "dask":
        raise UserError("--scheduler: a Dask scheduler is used by --executor dask only; add --executor dask or drop --scheduler")
    _require_store(db)
    if executor == "dask":
        require("bench", "distributed", why="--executor dask")
    if embedder != "hash":
        require("sim", why="MiniLM embeddings; --embedder hash needs none")
    if oracle_tasks and parser is not None:
        raise UserError("--parser: with --oracle-tasks nothing is parsed; drop one of them")
    from corelnav.bench.session import run_bench
    from corelnav.bench.store import mask_command
    from engine.policies.presets import make_policy

    overrides = _overrides(sets, protocol)
    from engine.policies.config import parse_value

    knobs = {k.split(".", 1)[1]: parse_value(v, k) for k, v in overrides.items() if k.startswith("noise.")}
    overrides = {k: v for k, v in overrides.items() if not k.startswith("noise.")}
    perception: dict[str, Any] = ({"profile": noise} if noise else {}) | knobs
    if perception:
        from adapters.perception import PerceptionSpec

        try:
            PerceptionSpec.model_validate(perception)
        except ValueError as e:
            raise UserError(f"--noise/--set noise.*: {str(e).splitlines()[0]} ({'; '.join(str(e).splitlines()[1:3])})") from None
    for m in names:
        make_policy(m, overrides)  # validates --set against every method
    sizes: list[int | None] = list(dict.fromkeys(_int_list(robots, "--robots"))) if robots else [None]
    if not sizes or any(not 1 <= k <= 4 for k in sizes if k is not None):  # what the episode generator makes
        raise UserError(f"--robots: expected team sizes from 1 to 4, e.g. 1,2,3,4, got '{robots}'")
    result = run_bench(
        suite=suite, methods=names, episodes=n, seed=seed, workers=workers or (os.cpu_count() or 1), executor=executor,
        scheduler=scheduler, db=db, logs_dir=logs_dir, sizes=sizes, ticks=ticks, embedder=embedder, overrides=overrides,
        json_path=json_path, md_path=md_path, command=mask_command(sys.argv),  # argument by argument, URL passwords masked
        perception=perception, oracle_tasks=oracle_tasks, parser=parser,
    )
    click.echo(result.markdown)
    if result.episodes and result.ok == 0:
        first = (result.first_error or "")[:200]
        raise CheckFailed(f"no episode ran: all {result.failed} of {result.episodes} failed (their errors are in the store); first: {first}")


def _require_store(db: str | None) -> None:
    require("bench", "sqlalchemy", "tqdm", why="the results store")
    if db is not None and db.startswith("postgresql"):
        require("postgres", why=f"--db {db.split(':', 1)[0]}://...")


@main.command()
@click.option("--db", "db", default=None, help="SQLAlchemy URL of the results store (default sqlite:///runs/results.db).")
@click.option("--suite", type=click.Choice(choices.SUITES), default=None, help="Only this suite.")
@click.option("--methods", default=None, metavar="A,B,...", help="Comma-separated presets; the first is the reference for the CIs.")
@click.option("--json", "json_path", default=None, type=click.Path(dir_okay=False),
              help="Write a JSON file: per row (method and config) the paper's figures, per episode its outcome, "
                   "and how many failed.")
@click.option("--md", "md_path", default=None, type=click.Path(dir_okay=False), help="Write the tables as Markdown.")
def report(db: str | None, suite: str | None, methods: str | None, json_path: str | None, md_path: str | None) -> None:
    """Rebuild every table from the results store alone.

    One row per method and config (and tick budget and code version, where those
    differ); a method stored under several configs is labelled with what differs.
    """
    _require_store(db)
    from corelnav.bench.session import report_tables

    names = _method_list(methods) if methods is not None else None
    click.echo(report_tables(db=db, suite=suite, methods=names, json_path=json_path, md_path=md_path))


def _register_optional_commands() -> None:
    """Commands whose modules live beside the CLI (robot bridge, visualization)."""
    from corelnav.robot_commands import ingest, live

    main.add_command(live)
    main.add_command(ingest)
    from corelnav.viz.commands import export, figure, view

    main.add_command(view)
    main.add_command(export)
    main.add_command(figure)


_register_optional_commands()


if __name__ == "__main__":  # pragma: no cover
    main()
