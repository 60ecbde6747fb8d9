"""The mission file: who, where, what to find, with which sensors and budget.

A mission is plain JSON (``missions/*.json``). It is embedded whole in the log's
``MissionStarted`` event, so a log alone is enough to replay or fork the run.

``ground_truth`` and ``world`` are for the adapter and the metrics only: reducers keep
nothing of them and no policy may read them (see ``engine/reducers/mission.py``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError

from engine.events.base import Frozen, Pose
from engine.events.types import TaskSpec


class RobotSpec(Frozen):
    id: str
    start: Pose
    radius: float = 0.18


class SensorSpec(Frozen):
    """Per-robot pinhole RGB-D camera and panorama (defaults follow the paper's robots)."""

    width: int = Field(160, ge=16, le=640)
    height: int = Field(120, ge=12, le=480)
    hfov_deg: float = Field(79.0, gt=10.0, lt=170.0)
    camera_height_m: float = 0.88
    depth_min_m: float = 0.5
    depth_max_m: float = 5.0
    rgb: bool = True
    panorama_views: int = Field(12, ge=4, le=36)
    panorama_rgb: bool = True


class MapSpec(Frozen):
    """The shared occupancy grid (0.075 m cells, as in the paper)."""

    size_m: float = Field(48.0, gt=2.0, le=200.0)
    resolution: float = Field(0.075, gt=0.01, le=1.0)


class LLMSpec(Frozen):
    """An OpenAI-compatible endpoint. The key is read from ``api_key_env`` at call time."""

    base_url: str = "http://127.0.0.1:8000/v1"
    model: str = "qwen3-vl-plus"
    api_key_env: str = "CORELNAV_API_KEY"
    timeout_s: float = 30.0
    max_retries: int = 3
    backoff_s: float = 0.5
    max_requests_per_minute: int = 0


class ModelsSpec(Frozen):
    """Which provider answers each kind of model request (see ``adapters/models``)."""

    embedder: Literal["minilm", "hash"] = "minilm"
    verifier: Literal["geometric", "llm"] = "geometric"
    parser: Literal["rules", "llm"] = "rules"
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
    noise: dict[str, Any] = Field(default_factory=dict)
    world: dict[str, Any] | None = None
    ground_truth: dict[str, Any] | None = None
    bridge: dict[str, Any] | None = None
    suite: str | None = None


class MissionError(ValueError):
    """A mission file that cannot be used; the message is one line naming file and field."""


def _first_error(path: str, exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err.get("loc", ())) or "(top level)"
    return f"{path}: field '{loc}': {err.get('msg', 'invalid')}"


def load_mission(path: str | Path) -> Mission:
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise MissionError(f"{p}: mission file not found") from None
    except OSError as e:
        raise MissionError(f"{p}: cannot read mission file ({e.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise MissionError(f"{p}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    return mission_from_dict(data, str(p))


def mission_from_dict(data: Any, where: str = "mission") -> Mission:
    if not isinstance(data, dict):
        raise MissionError(f"{where}: expected a JSON object at the top level")
    try:
        return Mission.model_validate(data)
    except ValidationError as e:
        raise MissionError(_first_error(where, e)) from None


def save_mission(mission: Mission, path: str | Path) -> None:
    Path(path).write_text(json.dumps(mission.model_dump(mode="json"), indent=1, sort_keys=True) + "\n")
