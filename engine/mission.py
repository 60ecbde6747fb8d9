"""The mission file: who, where, what to find, with which sensors and budget.

A mission is plain JSON (``missions/*.json``). It is embedded whole in the log's
``MissionStarted`` event, so a log alone is enough to replay or fork the run.

``ground_truth`` and ``world`` are for the adapter and the metrics only: reducers keep
nothing of them and no policy may read them (see ``engine/reducers/mission.py``).

Validation (:func:`load_mission`, :func:`mission_from_dict`) refuses a mission that
cannot run, before anything runs, with one line naming the file, the field and what was
expected (:class:`MissionError`): a file too large or nested too deeply to parse safely,
a schema version this engine does not read, a non-finite number anywhere, duplicate
ids, control characters in names and ids, a clause with the wrong number of supports,
a start outside the shared map, and more tasks, robots or instruction text than the
limits below. The adapter checks what only it knows (the simulator: a start inside a
wall, see ``adapters.sim.world.check_mission_world``).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError

from engine.events.base import Frozen, Pose
from engine.events.types import PREDICATE_ARITY, TaskSpec

# ----------------------------------------------------------------------------- limits
#
# Every limit is far above what the paper's missions need and far below what hangs the
# engine; a mission past one is refused before it runs, with the limit in the message.

#: the mission schema versions this engine reads (``schema_version``)
SCHEMA_VERSIONS: tuple[int, ...] = (1,)
#: a mission file's size, checked before it is parsed: a generated mission with its
#: embedded world is ~20 KB, so 16 MiB leaves room for any hand-built house and still
#: bounds the memory and time a single ``json.loads`` may take
MAX_FILE_BYTES = 16 * 1024 * 1024
#: JSON nesting; the deepest real field is 5 levels (``ground_truth.tasks.t0.
#: success_viewpoints[i][j]``); 64 keeps ``json`` and pydantic far from Python's recursion
#: limit (1000) and is checked without recursing
MAX_JSON_DEPTH = 64
#: the paper's instructions are one or two sentences (under 200 characters); the rule
#: parser and an LLM prompt grow with the text (a 1 MB instruction parsed into ~28,000 tasks)
MAX_INSTRUCTION_CHARS = 2_000
#: the paper's missions hold 1-3 tasks (an object and a relational goal); each open task
#: costs verification requests and allocation work every tick
MAX_TASKS = 16
#: clauses of one task: the paper's relational goals have one or two
MAX_CLAUSES = 8
#: the paper uses teams of 2-4 robots (the episode generator makes 1-4); every robot is
#: rendered and planned every tick and Eq. 4's joint assignment grows with the team
#: (10,000 robots hung at tick 0), so 16 is four times the largest team
MAX_ROBOTS = 16
#: names and ids become file names, event sources and ROS namespaces
MAX_NAME_CHARS = 200
MAX_ID_CHARS = 64

_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")
#: free text (the instruction) may hold tabs and line breaks, nothing else below U+0020
_TEXT_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]")
_JSON_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]')


class RobotSpec(Frozen):
    id: str
    start: Pose
    #: the robot's disc (m): the paper's robots are ~0.18 m; 2 m bounds any real one
    radius: float = Field(0.18, gt=0.0, le=2.0)


#: the turns of a panorama taken by rotating in place (``SensorSpec.panorama = rotate``)
PANORAMA_TURNS = 12


class SensorSpec(Frozen):
    """Per-robot pinhole RGB-D camera and panorama (defaults follow the paper's robots)."""

    width: int = Field(160, ge=16, le=640)
    height: int = Field(120, ge=12, le=480)
    hfov_deg: float = Field(79.0, gt=10.0, lt=170.0)
    camera_height_m: float = Field(0.88, gt=0.0, le=3.0)
    depth_min_m: float = Field(0.5, ge=0.0, le=100.0)
    depth_max_m: float = Field(5.0, gt=0.0, le=100.0)
    rgb: bool = True
    panorama_views: int = Field(12, ge=4, le=36)
    panorama_rgb: bool = True
    #: ``free``: a panoramic camera, the paper's robots (a panorama costs no ticks);
    #: ``rotate``: a robot turns in place for one (``PANORAMA_TURNS`` 30-degree turns, a
    #: tick each) and the panorama arrives when the turn is complete
    panorama: Literal["free", "rotate"] = "free"


class MapSpec(Frozen):
    """The shared occupancy grid (0.075 m cells, as in the paper)."""

    size_m: float = Field(48.0, gt=2.0, le=200.0)
    resolution: float = Field(0.075, gt=0.01, le=1.0)


class LLMSpec(Frozen):
    """An OpenAI-compatible endpoint. The key is read from ``api_key_env`` at call time.

    Where an endpoint comes from is the caller's business (``corelnav/providers.py``):
    ``run`` may take ``base_url`` and ``api_key_env`` from the mission file the user gave
    (or the command line, the environment, the user's config file); anything that
    starts from a *log* (``whatif``) never does: a log received from someone else must
    not choose where requests go nor which environment variable is sent. The tuning
    fields are bounded so that a logged one cannot stall a fork either.
    """

    base_url: str = "http://127.0.0.1:8000/v1"
    model: str = "qwen3-vl-plus"
    api_key_env: str = Field("CORELNAV_API_KEY", pattern=r"^[A-Za-z_][A-Za-z0-9_]*$")
    timeout_s: float = Field(30.0, gt=0.0, le=600.0)
    max_retries: int = Field(3, ge=0, le=10)
    backoff_s: float = Field(0.5, ge=0.0, le=60.0)
    max_requests_per_minute: int = Field(0, ge=0)
    #: for the offline stand-in server only (``tools/standin_llm.py``): a VLN-Game-style
    #: request's evidence table rides in the body's ``metadata``, which no model reads, so
    #: that the stand-in can answer a prompt that carries only images and the instruction
    evidence_metadata: bool = False


class ModelConfigError(ValueError):
    """The model configuration the user gave (or did not give) cannot serve a request.

    Raised by a provider instead of answering: the gateway lets it through (it is not a
    model's answer and is never recorded as one), and the command line exits 2 with its
    one line, which names what to configure and never quotes a key.
    """


class ModelsSpec(Frozen):
    """Which provider answers each kind of model request (see ``adapters/models``)."""

    embedder: Literal["minilm", "hash"] = "minilm"
    verifier: Literal["geometric", "llm"] = "geometric"
    parser: Literal["rules", "llm"] = "rules"
    #: ``assign_frontiers`` (the Co-NavGPT baseline's planner): ``standin`` is the offline
    #: stand-in (``adapters.models.planner``), not a language model
    planner: Literal["standin", "llm"] = "standin"
    llm: LLMSpec = LLMSpec()


class Mission(Frozen):
    schema_version: int = 1
    name: str
    seed: int = 0
    backend: Literal["sim", "robot"] = "sim"
    instruction: str
    tasks: tuple[TaskSpec, ...] = ()
    robots: tuple[RobotSpec, ...] = Field(min_length=1)
    sensors: SensorSpec = SensorSpec()
    map: MapSpec = MapSpec()
    budget_ticks: int = Field(600, ge=1, le=100_000)
    models: ModelsSpec = ModelsSpec()
    #: legacy perception knobs (read by ``adapters/sim/noise.py`` as ``perception`` knobs)
    noise: dict[str, Any] = Field(default_factory=dict)
    #: the detector model every adapter is seen through (``adapters/perception.py``):
    #: ``profile`` (oracle, realistic, harsh) and any knob overrides; checked by the adapter
    perception: dict[str, Any] = Field(default_factory=dict)
    world: dict[str, Any] | None = None
    ground_truth: dict[str, Any] | None = None
    bridge: dict[str, Any] | None = None
    suite: str | None = None


class MissionError(ValueError):
    """A mission file that cannot be used; the message is one line naming file and field."""


def _loc(parts: tuple[Any, ...] | list[Any]) -> str:
    """A field path as people write it: ``robots[1].start.x``."""
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _first_error(path: str, exc: ValidationError) -> str:
    err = exc.errors()[0]
    msg = str(err.get("msg", "invalid")).splitlines()[0] if err.get("msg") else "invalid"
    return f"{path}: field '{_loc(tuple(err.get('loc', ())))}': {msg}"


def _too_deep(text: str, limit: int = MAX_JSON_DEPTH) -> int | None:
    """The line of the first bracket nested deeper than ``limit`` in JSON text, or None.

    A scan over strings and brackets (strings are skipped whole, escapes included), not
    a parse: it never recurses, so it is safe on input that would overflow ``json``.
    """
    if text.count("[") + text.count("{") <= limit:
        return None
    depth = 0
    for m in _JSON_TOKEN.finditer(text):
        c = m.group()
        if c in "[{":
            depth += 1
            if depth > limit:
                return text.count("\n", 0, m.start()) + 1
        elif c in "]}":
            depth -= 1
    return None


def _walk(data: Any) -> Iterator[tuple[tuple[Any, ...], Any, int]]:
    """Every value of a JSON-like tree with its path and depth, in document order, iteratively."""
    stack: list[tuple[tuple[Any, ...], Any, int]] = [((), data, 0)]
    while stack:
        path, v, depth = stack.pop()
        yield path, v, depth
        if depth > MAX_JSON_DEPTH:
            continue
        if isinstance(v, dict):
            stack.extend((path + (str(k),), x, depth + 1) for k, x in reversed(list(v.items())))
        elif isinstance(v, list | tuple):
            stack.extend((path + (i,), x, depth + 1) for i, x in reversed(list(enumerate(v))))


def _tree_fine(data: Any) -> bool:
    """Whether no value is nested too deeply and every number is finite: the check of
    :func:`_tree_problem` without the paths (a log's mission, world included, holds tens
    of thousands of values; building a path for each cost a fork 20 ms, issue 12)."""
    stack: list[tuple[Any, int]] = [(data, 0)]
    while stack:
        v, depth = stack.pop()
        if depth > MAX_JSON_DEPTH:
            return False
        if isinstance(v, dict):
            stack.extend((x, depth + 1) for x in v.values())
        elif isinstance(v, list | tuple):
            stack.extend((x, depth + 1) for x in v)
        elif isinstance(v, float) and not math.isfinite(v):
            return False
    return True


def _tree_problem(data: Any) -> tuple[str, str] | None:
    """A value nested too deeply or a number that is not finite (NaN, Infinity)."""
    if _tree_fine(data):
        return None
    for path, v, depth in _walk(data):
        if depth > MAX_JSON_DEPTH:
            return _loc(path[:4]) + "...", f"nested deeper than {MAX_JSON_DEPTH} levels (the limit of a mission file)"
        if isinstance(v, float) and not math.isfinite(v):
            return _loc(path), f"expected a finite number, got {v}"
    return None


def _text_problem(value: str, limit: int, control: re.Pattern[str] = _CONTROL, what: str = "") -> str | None:
    if len(value) > limit:
        return f"{len(value)} characters; at most {limit}{what}"
    bad = control.search(value)
    if bad is not None:
        return f"contains the control character U+{ord(bad.group()):04X}; expected printable text"
    return None


def _id_problem(value: str, what: str) -> str | None:
    return f"expected a non-empty {what}" if not value else _text_problem(value, MAX_ID_CHARS)


def _problems(m: Mission) -> Iterator[tuple[str, str]]:
    """What makes a well-typed mission impossible to run, as (field, expectation)."""
    if (p := _text_problem(m.name, MAX_NAME_CHARS)) is not None:
        yield "name", p
    if (p := _text_problem(m.instruction, MAX_INSTRUCTION_CHARS, _TEXT_CONTROL, " per instruction")) is not None:
        yield "instruction", p
    if len(m.robots) > MAX_ROBOTS:
        yield "robots", f"{len(m.robots)} robots; at most {MAX_ROBOTS} per mission (the paper's teams have 2-4)"
    if len(m.tasks) > MAX_TASKS:
        yield "tasks", f"{len(m.tasks)} tasks; at most {MAX_TASKS} per mission"
    seen: dict[str, int] = {}
    for i, r in enumerate(m.robots):
        if (p := _id_problem(r.id, "robot id")) is not None:
            yield f"robots[{i}].id", p
        elif r.id in seen:
            yield f"robots[{i}].id", f"duplicate robot id '{r.id}' (also robots[{seen[r.id]}])"
        seen.setdefault(r.id, i)
    task_ids: dict[str, int] = {}
    for i, t in enumerate(m.tasks):
        where = f"tasks[{i}]"
        if (p := _id_problem(t.id, "task id")) is not None:
            yield f"{where}.id", p
        elif t.id in task_ids:
            yield f"{where}.id", f"duplicate task id '{t.id}' (also tasks[{task_ids[t.id]}])"
        task_ids.setdefault(t.id, i)
        if (p := _text_problem(t.text, MAX_INSTRUCTION_CHARS, _TEXT_CONTROL)) is not None:
            yield f"{where}.text", p
        if (p := _id_problem(t.target, "object category")) is not None:
            yield f"{where}.target", p
        if len(t.clauses) > MAX_CLAUSES:
            yield f"{where}.clauses", f"{len(t.clauses)} clauses; at most {MAX_CLAUSES} per task"
        rhos: set[str] = set()
        for k, c in enumerate(t.clauses):
            cw = f"{where}.clauses[{k}]"
            if (p := _id_problem(c.rho, "clause id")) is not None:
                yield f"{cw}.rho", p
            elif c.rho in rhos:
                yield f"{cw}.rho", f"duplicate clause id '{c.rho}' in task '{t.id}'"
            rhos.add(c.rho)
            need = PREDICATE_ARITY[c.predicate]
            if len(c.supports) != need:
                objects = "object" if need == 1 else "objects"
                yield f"{cw}.supports", f"'{c.predicate}' takes {need} support {objects}, got {len(c.supports)}"
            for j, sup in enumerate(c.supports):
                if (p := _id_problem(sup, "object category")) is not None:
                    yield f"{cw}.supports[{j}]", p
    s = m.sensors
    if s.depth_min_m >= s.depth_max_m:
        yield "sensors.depth_min_m", f"expected less than depth_max_m ({s.depth_max_m}), got {s.depth_min_m}"
    yield from _start_problems(m)
    if (tp := _tree_problem(m.model_dump(mode="python"))) is not None:
        yield tp


def _start_problems(m: Mission) -> Iterator[tuple[str, str]]:
    """Every start inside the shared map: a square of ``map.size_m`` centred on the team's
    mean start (as ``engine.reducers.mission`` lays it out), less one cell at the border.
    The start named is the one farthest from the centre (the later one of a tie)."""
    if not m.robots or len(m.robots) > MAX_ROBOTS:
        return
    half = m.map.size_m / 2.0 - m.map.resolution
    cx = sum(r.start.x for r in m.robots) / len(m.robots)
    cy = sum(r.start.y for r in m.robots) / len(m.robots)
    off, worst = max((round(max(abs(r.start.x - cx), abs(r.start.y - cy)), 3), i) for i, r in enumerate(m.robots))
    if off > half:
        r = m.robots[worst]
        yield (f"robots[{worst}].start",
               f"({r.start.x:g}, {r.start.y:g}) is outside the shared map (a {m.map.size_m:g} m square centred on the "
               f"team's mean start ({cx:g}, {cy:g}) holds every start); move the start or raise map.size_m")


def check_mission(mission: Mission, where: str = "mission") -> Mission:
    """Raise :class:`MissionError` for the first reason ``mission`` cannot run; return it."""
    for loc, msg in _problems(mission):
        raise MissionError(f"{where}: field '{loc}': {msg}")
    return mission


def load_mission(path: str | Path) -> Mission:
    p = Path(path)
    if "\x00" in str(path):
        raise MissionError("mission path contains a NUL byte")
    try:
        with open(p, "rb") as f:  # at most the limit: never a whole huge file (or an endless FIFO)
            raw = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise MissionError(f"{p}: mission file not found") from None
    except IsADirectoryError:
        raise MissionError(f"{p}: is a directory, expected a mission file (.json)") from None
    except OSError as e:
        raise MissionError(f"{p}: cannot read mission file ({e.strerror})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise MissionError(f"{p}: larger than {MAX_FILE_BYTES // (1024 * 1024)} MiB, the limit of a mission file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise MissionError(f"{p}: not UTF-8 text (byte {e.start}); expected a JSON mission file") from None
    line = _too_deep(text)
    if line is not None:
        raise MissionError(f"{p}: JSON nested deeper than {MAX_JSON_DEPTH} levels (line {line}); the limit of a mission file")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise MissionError(f"{p}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    except RecursionError:  # the scan above should make this unreachable
        raise MissionError(f"{p}: JSON nested too deeply to parse") from None
    return mission_from_dict(data, str(p))


def mission_from_dict(data: Any, where: str = "mission") -> Mission:
    """Validate a mission (a file's JSON, or a log's ``MissionStarted.mission``)."""
    if not isinstance(data, dict):
        raise MissionError(f"{where}: expected a JSON object at the top level")
    version = data.get("schema_version", 1)
    if type(version) is not int or version not in SCHEMA_VERSIONS:
        supported = ", ".join(str(v) for v in SCHEMA_VERSIONS)
        raise MissionError(f"{where}: field 'schema_version': expected {supported} (the mission schema this corelnav "
                           f"reads), got {version!r}")
    problem = _tree_problem(data)
    if problem is not None:
        raise MissionError(f"{where}: field '{problem[0]}': {problem[1]}")
    try:
        mission = Mission.model_validate(data)
    except ValidationError as e:
        raise MissionError(_first_error(where, e)) from None
    return check_mission(mission, where)


def save_mission(mission: Mission, path: str | Path) -> None:
    Path(path).write_text(json.dumps(mission.model_dump(mode="json"), indent=1, sort_keys=True) + "\n")
