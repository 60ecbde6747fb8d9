"""Policy configuration: every weight under the paper's symbol, every switch a preset uses.

``--set KEY=VALUE`` addresses these by dotted path (``joint.w_u=1.5``,
``verify.theta_z=0.8``); an unknown key, or a value that is not a finite number where a
number is expected (``nan``, ``inf``, ``1e999``), is bad input (exit 2).
"""

from __future__ import annotations

import copy
import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError


class Section(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class FieldConfig(Section):
    """Eq. 2: ``a_nj = lambda_n cos(e_tau, e_n) + lambda_o cos(e_tau, e_j)``, bandwidth ``sigma``."""

    lambda_n: float = Field(0.5, ge=0.0, le=1.0)
    lambda_o: float = Field(0.5, ge=0.0, le=1.0)
    sigma: float = Field(1.5, gt=0.0, description="field bandwidth (m)")
    context_radius_m: float = Field(2.0, gt=0.0, description="nearby categories in d_j")
    context_max: int = Field(3, ge=0, description="at most this many nearby categories in d_j (the nearest, named alphabetically)")


class ShortlistConfig(Section):
    """Eq. 3 per-robot shortlist ``P_i(f)``; bars are fixed typical scales."""

    K: int = Field(4, ge=1, le=16)
    eta: float = Field(0.5, ge=0.0, description="terminal-view bonus weight")
    w_u: float = 1.0
    w_d: float = 0.5
    w_o: float = 1.0
    w_b: float = 0.8
    w_a: float = 0.5
    w_h: float = 0.3
    scale_gain_cells: float = Field(3000.0, gt=0.0, description="typical G_i (map cells; one 5 m view ~ 3000)")
    scale_actions: float = Field(60.0, gt=0.0)
    rollout_len_m: float = Field(1.5, ge=0.0)
    rollout_samples: int = Field(3, ge=1)
    min_frontier_cells: int = Field(6, ge=1)
    frontier_reach_m: float = Field(1.0, ge=0.0, description="goal may stand this far from a frontier with no traversable cell")
    pocket_max_m2: float = Field(1.0, ge=0.0, description="enclosed unknown pockets up to this area (furniture insides) are not frontiers")
    visited_m: float = Field(0.5, ge=0.0, description="a frontier this close to a goal a robot already reached is dropped")
    max_frontiers: int = Field(32, ge=1, description="frontier clusters kept per tick (largest first)")
    frontier_segment_m: float = Field(3.0, gt=0.0, description="long frontier clusters are split into tiles this wide")
    rollout_extend_m: float = Field(0.5, ge=0.0, description="rollout continues this far past f into unknown")
    vis_factor: int = Field(2, ge=1, le=8, description="visibility is ray-cast on cells this many map cells wide")
    hfov_deg: float = Field(79.0, gt=0.0, le=360.0, description="camera HFOV when the robot has no intrinsics")
    vis_range_m: float = Field(5.0, gt=0.0, description="predicted visibility range (depth_max)")
    scale_d: float = Field(1.0, gt=0.0, description="typical directional prior D")
    scale_o: float = Field(1.0, gt=0.0, description="typical object heat O")
    scale_reuse: float = Field(1.0, gt=0.0, description="typical reuse fraction R")
    sector_sigma_deg: float = Field(45.0, gt=0.0, description="angular bandwidth of the directional prior")
    bonus_radius_m: float = Field(3.0, gt=0.0, description="B: frontier within this distance of an UNCERTAIN target")
    bonus_min_angle_deg: float = Field(60.0, ge=0.0, description="B: bearing differs this much from observed sectors")
    view_min_m: float = Field(0.8, ge=0.0, description="complementary viewpoints of UNCERTAIN targets: at least this far from the target")
    view_max_m: float = Field(2.0, ge=0.0, description="complementary viewpoints: at most this far (0 = no viewpoints, frontiers only)")
    view_stranded: bool = Field(
        True, description="a verified target no robot could be assigned to (no approach pose on the map yet) gets viewpoints and B = 1 too"
    )


class JointConfig(Section):
    """Eq. 4 joint team assignment ``Q_A`` with hysteresis ``Delta_h``."""

    enabled: bool = True
    w_u: float = 1.0
    w_o: float = 1.0
    w_b: float = 0.8
    w_s: float = 0.4
    w_a: float = 0.5
    w_h: float = 0.3
    w_c: float = 0.5
    delta_h: float = Field(2.0, ge=0.0, description="keep the previous tuple unless dQ >= delta_h")
    min_separation_m: float = Field(1.0, ge=0.0)
    scale_sep_m: float = Field(8.0, gt=0.0)
    exact_max_tuples: int = Field(4096, ge=1, description="exhaustive search up to this many tuples")
    beam_width: int = Field(64, ge=1)
    scale_gain_cells: float = Field(3000.0, gt=0.0, description="typical G_union per robot (map cells)")
    scale_actions: float = Field(120.0, gt=0.0, description="typical A_sum (primitives, whole team)")
    scale_o: float = Field(1.0, gt=0.0, description="typical <O>")
    scale_reuse: float = Field(1.0, gt=0.0, description="typical <R>")
    sep_cap_m: float = Field(8.0, gt=0.0, description="d_geo saturates here (bounded Dijkstra)")
    conflict_cell_m: float = Field(0.5, gt=0.0, description="corridor cells for the conflict C")
    prev_match_m: float = Field(1.0, ge=0.0, description="a previous goal is still valid if a feasible frontier lies this close")


class ExplorationConfig(Section):
    """Which exploration strategy and how often it replans."""

    strategy: Literal["corelnav", "greedy", "cost_utility", "no_joint", "co_navgpt", "vln_game"] = "corelnav"
    replan_every: int = Field(8, ge=1)
    cost_utility_beta: float = Field(1.0, ge=0.0, description="Julia et al. path-cost weight")
    goal_reached_m: float = Field(0.5, gt=0.0, description="an exploration goal counts as reached this close (policy and reducer alike)")
    planner_frontiers: int = Field(4, ge=1, le=16, description="co_navgpt: the largest frontiers described to the planner (Co-NavGPT: 4)")
    planner_objects: int = Field(24, ge=0, le=200, description="co_navgpt: at most this many mapped objects described (the nearest to a robot)")
    vln_frontiers: int = Field(6, ge=1, description="vln_game: the frontiers nearest by path that are scored (VLN-Game: 6)")
    vln_window_m: float = Field(1.5, gt=0.0, description="vln_game: a frontier scores the similarity of instances this far either side (VLN-Game: a 3 m window)")
    vln_switch: float = Field(0.6, description="vln_game: the best-scoring frontier wins from this score up, else the nearest (MiniLM's scale)")


class TasksConfig(Section):
    """How the mission's tasks reach the method.

    ``pool``: all at once, in one shared task pool (CoRelNav). ``sequential``: the paper's
    protocol for external baselines (Sec. IV-A): the next task is issued only after the
    previous one terminated (its target was reached).
    """

    protocol: Literal["pool", "sequential"] = "pool"


class TeamConfig(Section):
    """What the robots share.

    ``shared``: one map, instance set, topology, hypotheses and task pool (CoRelNav and
    its ablations). ``none``: nothing — each robot folds only its own observations into
    its own view of the mission and decides from it alone (VLN-Game (Dual),
    ``engine/reducers/views.py``); only the protocol's messages (the tasks issued, a
    task's end) reach every robot.
    """

    sharing: Literal["shared", "none"] = "shared"


class VerifyConfig(Section):
    """Sec. III-E candidate decision, verification and aggregation."""

    enabled: bool = True
    cross_node: bool = True
    min_support: float = Field(
        1.5,
        ge=0.0,
        description="a target candidate's detections must support c_tar by this summed score "
        "(two clear sightings): a single false-positive blob is never a target",
    )
    theta_s: float = Field(
        0.1,
        description="s_n threshold; 0.1 (not 0.25) because the hash embedder's cos(c_tar, node text) is "
        "1/sqrt(#words) ~ 0.2 for a node listing 10+ categories (MiniLM's s_n are 0.26-0.55, z does the work)",
    )
    theta_z: float = 0.5
    eps: float = 1e-3
    max_attempts: int = Field(3, ge=1)
    cooldown: int = Field(8, ge=0, description="ticks before a hypothesis is asked again after a non-YES verdict (the reducer folds with it)")
    roi_m: float = Field(4.0, gt=0.0)
    max_requests_per_tick: int = Field(2, ge=1)
    send_image: bool = Field(
        False,
        description="attach the rendered evidence PNG (for VLM verifiers); off by default because "
        "PNG bytes enter the request key and would tie replay to one PNG encoder build",
    )
    image_px: int = Field(256, ge=64, le=1024, description="side of the rendered evidence image")
    surface_rows: bool = Field(
        True,
        description="evidence rows box the surfaces behind the voxel centres (half a voxel beyond them, as instance "
        "boxes do); centres alone make every box a voxel short and passed under(bed, lamp) for a lamp on a nightstand "
        "beside the bed. Logs recorded before it replay with false",
    )
    style: Literal["structured", "vln_game"] = Field(
        "structured",
        description="structured: the instance table and clauses, the deterministic gate (CoRelNav); vln_game: VLN-Game's "
        "candidate image (top view, candidate marked, and its first RGB frame) judged correct or incorrect, no gate",
    )
    node_points: Literal["at_node", "live"] = Field(
        "at_node",
        description="single-node evidence E_n(h): each instance's points as they were when node n was made (the paper's "
        "E_n), or the live point cache (live: what later views, by any robot, added too; then w/o cross-node "
        "aggregation still saw what aggregation would have brought). Logs before it replay with live",
    )
    send_resolution: bool = Field(
        True,
        description="the request states the rows' voxel side (resolution_m); the geometric verifier then allows half a "
        "voxel more in its vertical tests, for surfaces that touch read a voxel apart (a lamp on a cabinet failed "
        "under(cabinet, lamp) at exactly VERTICAL_TOL). Logs recorded before it replay with false",
    )


class TargetConfig(Section):
    """Final robot–target assignment (approach poses, Hungarian)."""

    approach_min_m: float = Field(0.3, ge=0.0, description="approach band from the observed footprint (m)")
    approach_max_m: float = Field(
        0.6, gt=0.0, description="0.6 + arrive_m 0.25 stays inside the 1.0 m success distance with margin for the point cache"
    )
    arrive_m: float = Field(0.25, gt=0.0, description="> the follower's 0.2 m reach radius, so an arrived robot closes")
    samples: int = Field(24, ge=4)
    success_margin_m: float = Field(
        0.1,
        ge=0.0,
        le=0.5,
        description="a robot closes on its target this much inside the success distance (1.0 m less two cells) of the "
        "observed footprint: the map is off the world by the localization error. With none (logs before it), four "
        "realistic-noise episodes closed 1.00-1.08 m from the true object, believing they were 0.9 m from it",
    )
    seen_side_at_approach: bool = Field(
        True,
        description="a robot within arrive_m of an approach pose on a flat target's seen side counts as on that side: "
        "the follower stops up to its reach radius short, and 0.1 m behind the seen plane of a partly seen armchair a "
        "robot at its approach pose neither closed (not on the seen side) nor stepped (already within reach) for 580 "
        "ticks. A robot behind the wall a target hangs on is at least the clearance plus the wall away from any "
        "approach pose. Logs before it replay with false",
    )
    footprint_above_floor: bool = Field(
        True,
        description="a target's footprint (approach poses, the distance a robot closes at) is drawn from its points above "
        "the floor band (mapping.obstacle_z_min_m) when it has any: a mask bled onto the rug under a bed stretched the "
        "bed's footprint 0.45 m toward the robot, which closed 1.07 m from the bed. Logs before it replay with false",
    )
    final_heading_tol_deg: float = Field(
        20.0,
        gt=0.0,
        le=90.0,
        description="a final step toward the target turns (30-degree primitives) only while the bearing is more than this "
        "off, i.e. when a turn brings it closer by over 10 degrees. At exactly half a turn (15, logs before it) a robot "
        "turned left and right for 490 ticks: its estimated position moved a little with each turn (camera offset, the "
        "target's box growing), so the bearing read +16 degrees after one turn and -16 after the next",
    )


class PlanningConfig(Section):
    clearance_m: float = Field(0.3, ge=0.0, description="robot radius 0.18 m plus margin for 30-degree turns and 0.25 m steps")
    clearance_min_m: float = Field(
        0.22, ge=0.0, description="fallback clearance when nothing is reachable with clearance_m (radius 0.18 m + 0.04 m)"
    )
    node_spacing_m: float = Field(2.0, gt=0.0, description="panorama when this far from every node")
    max_robots: int = Field(0, ge=0, description="0 = all robots; 1 = single-agent")
    require_known_free: bool = Field(True, description="never send a goal or path outside known free space")
    teammate_clearance_m: float = Field(
        0.5, ge=0.0, description="a path passing this close to a teammate's current pose is replanned around it (0 = off)"
    )
    teammate_horizon_m: float = Field(3.0, gt=0.0, description="... within this many metres of the robot along the path")


class MappingConfig(Section):
    """How the reducers build ``M_geo``, ``I_t`` and ``G_t`` (read from the logged config)."""

    voxel_m: float = Field(0.05, gt=0.0, description="instance point caches P_live_j are voxelized at this size (m)")
    pixel_stride: int = Field(2, ge=1, le=16, description="every n-th pixel row/column is back-projected into instances")
    min_pixels: int = Field(4, ge=1, description="an instance needs this many sampled pixels in a frame")
    obstacle_z_min_m: float = Field(0.08, description="points from this height up are obstacles (m)")
    obstacle_z_max_m: float = Field(1.6, description="points up to this height are obstacles (m)")
    robot_free_radius_m: float = Field(0.25, ge=0.0, description="the robot's own footprint is free space")
    trail_step_m: float = Field(0.25, gt=0.0, description="a trail point every this many metres")
    node_min_view_fraction: float = Field(0.002, ge=0.0, le=1.0, description="an instance covering this fraction of a view is visible from a node")
    node_edge_radius_m: float = Field(3.0, ge=0.0, description="topology nodes this close are joined by an edge")
    assoc_min_overlap: float = Field(0.25, gt=0.0, le=1.0, description="a detection joins an instance when this fraction of its voxels is within a voxel of the instance's points")
    assoc_track_overlap: float = Field(0.02, ge=0.0, le=1.0, description="... or this fraction when its track was on that instance recently")
    assoc_track_ticks: int = Field(20, ge=0, description="a track is recent for this many ticks")
    assoc_merge_overlap: float = Field(0.5, gt=0.0, le=1.0, description="instances overlapping this much (of the smaller, within assoc_merge_reach voxels) with alike labels are merged")
    assoc_merge_inside: float = Field(
        0.6,
        ge=0.0,
        le=1.0,
        description="... or when assoc_min_overlap of the smaller's voxels does and this fraction of its box lies inside "
        "the other's (two views of one object apart by pose drift); 0 turns it off",
    )
    assoc_merge_reach: int = Field(
        2,
        ge=1,
        le=3,
        description="merges count the smaller's voxels within this many voxels of the other's (joins: within one); "
        "two robots' views of one object lie apart by their drift",
    )
    assoc_merge_every: int = Field(10, ge=1, description="the merge pass runs every this many ticks (and after every panorama)")
    assoc_depth_band_m: float = Field(0.3, gt=0.0, description="a detection's pixels beyond this (or 3 robust sigmas) from its median depth are background")
    assoc_confirm_obs: int = Field(2, ge=1, description="a tentative instance joins I_t once this many detections (views) made it")
    assoc_confirm_support: float = Field(0.5, ge=0.0, description="... and their detection scores sum to at least this")
    assoc_min_score: float = Field(
        0.0, ge=0.0, le=1.0, description="a detection whose score (the detector's confidence) is below this is background; 0: every detection counts"
    )
    assoc_trim: float = Field(
        0.02, ge=0.0, lt=0.5, description="an instance's box leaves out this fraction of its voxels at each end of each axis (stray voxels of bleeding masks, noisy depth, drift)"
    )


class PolicyConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    field: FieldConfig = FieldConfig()
    shortlist: ShortlistConfig = ShortlistConfig()
    joint: JointConfig = JointConfig()
    exploration: ExplorationConfig = ExplorationConfig()
    tasks: TasksConfig = TasksConfig()
    team: TeamConfig = TeamConfig()
    verify: VerifyConfig = VerifyConfig()
    target: TargetConfig = TargetConfig()
    planning: PlanningConfig = PlanningConfig()
    mapping: MappingConfig = MappingConfig()


class ConfigKeyError(ValueError):
    """A ``--set`` key or value that the policy config does not accept."""


def parse_value(raw: str, key: str = "") -> Any:
    """A ``--set KEY=VALUE`` value: bool, int or finite float where it reads as one, else text."""
    low = raw.lower()
    if low in ("true", "false"):
        return low == "true"
    for cast in (int, float):
        try:
            value = cast(raw)
        except ValueError:
            continue
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigKeyError(f"policy setting '{key}': expected a finite number, got '{raw}'")
        return value
    return raw


def apply_overrides(cfg: PolicyConfig, overrides: dict[str, Any]) -> PolicyConfig:
    """Apply dotted-key overrides; raise ``ConfigKeyError`` naming the bad key."""
    data = cfg.model_dump()
    for key, value in overrides.items():
        parts = key.split(".")
        node: Any = data
        for i, p in enumerate(parts):
            if not isinstance(node, dict) or p not in node:
                valid = sorted(node) if isinstance(node, dict) else []
                where = ".".join(parts[:i]) or "(top level)"
                raise ConfigKeyError(f"unknown policy setting '{key}' (under {where} expected one of: {', '.join(valid)})")
            if i == len(parts) - 1:
                if isinstance(node[p], dict):
                    raise ConfigKeyError(f"policy setting '{key}' is a section; name one of its fields")
                if isinstance(value, float) and not math.isfinite(value):
                    raise ConfigKeyError(f"policy setting '{key}': expected a finite number, got {value}")
                # a text setting (a strategy name) takes the text as it is
                node[p] = parse_value(value, key) if isinstance(value, str) and not isinstance(node[p], str) else value
            else:
                node = node[p]
    try:
        return PolicyConfig.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        raise ConfigKeyError(f"policy setting '{loc}': {err['msg']}") from None


def parse_set_options(items: tuple[str, ...] | list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise ConfigKeyError(f"--set expects KEY=VALUE, got '{item}'")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


#: settings added after logs were recorded without them, with the value those logs ran under:
#: a logged config that lacks one rebuilds the policy that made it (:func:`logged_config`)
ABSENT_IN_OLD_LOGS: dict[tuple[str, str], Any] = {
    ("verify", "surface_rows"): False,
    ("verify", "send_resolution"): False,
    ("verify", "node_points"): "live",
    ("target", "final_heading_tol_deg"): 15.0,
    ("target", "success_margin_m"): 0.0,
    ("target", "footprint_above_floor"): False,
    ("target", "seen_side_at_approach"): False,
    ("planning", "teammate_clearance_m"): 0.0,
    ("shortlist", "view_stranded"): False,
}


def logged_config(config: dict[str, Any]) -> PolicyConfig:
    """The policy config a log recorded, with settings it predates at the values it ran under."""
    data = copy.deepcopy(config)
    for (section, key), value in ABSENT_IN_OLD_LOGS.items():
        node = data.setdefault(section, {})
        if isinstance(node, dict) and key not in node:
            node[key] = value
    return PolicyConfig.model_validate(data)
