"""Named policy presets: CoRelNav, its ablations and the baselines (Tables I–III).

Each preset is a set of overrides on the default ``PolicyConfig``; ``--set`` (and
``--protocol``) applies on top. External baselines get the paper's protocol for them,
``tasks.protocol = sequential`` (Sec. IV-A): the next task only after the previous one ended. ``single-agent`` also trims the mission to its first robot (see
``prepare_mission``), so the ablation really has one robot, not an idle second one.
"""

from __future__ import annotations

from typing import Any

from engine.mission import Mission
from engine.policies.config import PolicyConfig, apply_overrides, logged_config
from engine.policies.corelnav import CoRelNavPolicy

PRESETS: dict[str, dict[str, Any]] = {
    # the paper's method
    "corelnav": {},
    # Table I exploration baselines
    "greedy": {"exploration.strategy": "greedy"},
    "cost-utility": {"exploration.strategy": "cost_utility"},
    # Table III ablations
    "no-joint": {"exploration.strategy": "no_joint"},
    "single-agent": {"planning.max_robots": 1},
    "no-crossnode": {"verify.cross_node": False},
    # Table II baselines
    "embedding": {"verify.enabled": False},
    # Co-NavGPT (Yu et al., 2025), an external baseline of Table I: a planner model assigns
    # the frontiers over the shared map (engine.policies.conavgpt; offline a stand-in,
    # adapters.models.planner); the first detection of a target's category is taken as it,
    # no relation verification; tasks issued one after another (the paper's protocol)
    "co-navgpt": {"exploration.strategy": "co_navgpt", "verify.enabled": False, "tasks.protocol": "sequential"},
    # VLN-Game (Dual) (Yu et al., 2026), the external baseline of Table II: two robots
    # that share nothing (each folds and decides from its own view, engine.reducers.views),
    # each choosing frontiers as VLN-Game does (engine.policies.vlngame) and identifying
    # candidates from single views; tasks issued one after another (the paper's protocol)
    "vln-game-dual": {
        "team.sharing": "none",
        "exploration.strategy": "vln_game",
        "verify.cross_node": False,
        "verify.style": "vln_game",
        "tasks.protocol": "sequential",
    },
}


class UnknownPreset(ValueError):
    pass


def preset_config(name: str, overrides: dict[str, Any] | None = None) -> PolicyConfig:
    if name not in PRESETS:
        raise UnknownPreset(f"unknown policy preset '{name}' (expected one of: {', '.join(PRESETS)})")
    cfg = apply_overrides(PolicyConfig(), PRESETS[name])
    return apply_overrides(cfg, overrides or {})


def make_policy(name: str, overrides: dict[str, Any] | None = None) -> CoRelNavPolicy:
    return CoRelNavPolicy(preset=name, config=preset_config(name, overrides))


def policy_from_log(preset: str, config: dict[str, Any]) -> CoRelNavPolicy:
    """Rebuild the logged policy exactly (its full config is in ``MissionStarted``)."""
    return CoRelNavPolicy(preset=preset, config=logged_config(config))


def prepare_mission(mission: Mission, config: PolicyConfig) -> Mission:
    n = config.planning.max_robots
    if n > 0 and len(mission.robots) > n:
        return mission.model_copy(update={"robots": mission.robots[:n]})
    return mission
