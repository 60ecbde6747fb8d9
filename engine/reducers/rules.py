"""The thresholds the reducers fold with, read from the logged policy config.

A reducer that decides something a policy also decides (has a robot reached its
exploration goal? when may a hypothesis be asked again?) must use the policy's number,
not a constant of its own: after ``--set exploration.goal_reached_m=1`` both agree.
``MissionStarted.policy`` is the policy config and ``MissionStarted.max_rounds`` the
runtime's round limit; :func:`rules_from_started` turns them into :class:`FoldRules`,
which ``MissionState.rules`` carries. Map-building numbers (voxel size, obstacle band,
topology) live in the config's ``mapping`` section for the same reason: one logged
source for every threshold.

The reader is tolerant: a log written before a key existed folds with the default,
which is what that engine used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class FoldRules:
    """Every threshold a reducer needs (config key in brackets)."""

    #: an exploration goal counts as reached this close (``exploration.goal_reached_m``)
    goal_reached_m: float = 0.5
    #: ticks a non-YES, non-transport verdict keeps a hypothesis from being asked again
    #: (``verify.cooldown``)
    cooldown_ticks: int = 8
    #: policy rounds per tick (``MissionStarted.max_rounds``)
    max_rounds: int = 4
    #: instance point caches ``P_live_j`` are voxelized at this size (``mapping.voxel_m``)
    voxel_m: float = 0.05
    #: every n-th pixel row/column is back-projected into instances (``mapping.pixel_stride``)
    pixel_stride: int = 2
    #: an instance needs this many sampled pixels in a frame (``mapping.min_pixels``)
    min_pixels: int = 4
    #: points in this height band are obstacles (``mapping.obstacle_z_min_m/max_m``)
    obstacle_z_min_m: float = 0.08
    obstacle_z_max_m: float = 1.6
    #: the robot's own footprint is free space (``mapping.robot_free_radius_m``)
    robot_free_radius_m: float = 0.25
    #: a trail point every this many metres (``mapping.trail_step_m``)
    trail_step_m: float = 0.25
    #: an instance covering this fraction of a view is visible from a node
    #: (``mapping.node_min_view_fraction``)
    node_min_view_fraction: float = 0.002
    #: topology nodes this close are joined by an edge (``mapping.node_edge_radius_m``)
    node_edge_radius_m: float = 3.0
    #: association (``mapping.assoc_*``): a detection joins an instance when this
    #: fraction of its voxels lies within one voxel of the instance's points ...
    assoc_min_overlap: float = 0.25
    #: ... or this fraction when its track (robot, local id) was on that instance
    #: within ``assoc_track_ticks`` ticks (a tracker's word, checked by geometry)
    assoc_track_overlap: float = 0.02
    assoc_track_ticks: int = 20
    #: two instances are merged when this fraction of the smaller's voxels lies within
    #: ``assoc_merge_reach`` voxels of the other's, and their labels are alike; checked every
    #: ``assoc_merge_every`` ticks and after every panorama
    assoc_merge_overlap: float = 0.5
    assoc_merge_every: int = 10
    #: ... or when ``assoc_min_overlap`` of them does and this fraction of the smaller's
    #: box lies inside the other's: two views of one table, apart by drift (0: off)
    assoc_merge_inside: float = 0.6
    #: merges measure the overlap within this many voxels (joins within one)
    assoc_merge_reach: int = 2
    #: a detection's pixels farther than this (or 3 robust sigmas) from its median depth
    #: are background a bleeding mask took in (``mapping.assoc_depth_band_m``)
    assoc_depth_band_m: float = 0.3
    #: a tentative instance joins ``I_t`` once this many detections (views) made it ...
    assoc_confirm_obs: int = 2
    #: ... and their scores sum to this much (``mapping.assoc_confirm_*``)
    assoc_confirm_support: float = 0.5
    #: detections scoring below this are background (``mapping.assoc_min_score``; 0: every one counts)
    assoc_min_score: float = 0.0
    #: an instance's box (``InstanceRecord.bounds``) spans its voxels less this fraction
    #: at each end of each axis (``mapping.assoc_trim``; :func:`association.robust_bounds`)
    assoc_trim: float = 0.02
    #: every robot folds its own view of the mission besides the observer's state
    #: (``team.sharing = none``: VLN-Game (Dual); ``engine/reducers/views.py``)
    views: bool = False
    #: keep the first RGB frame each instance was detected in (``verify.style =
    #: vln_game``: VLN-Game shows the verifier that frame beside the top view)
    keep_rgb: bool = False


def _get(policy: dict[str, Any], section: str, key: str, default: Any) -> Any:
    sec = policy.get(section)
    if isinstance(sec, dict) and key in sec:
        return sec[key]
    return default


def rules_from_policy(policy: dict[str, Any], max_rounds: int = FoldRules.max_rounds) -> FoldRules:
    """The fold rules of a policy config (a ``PolicyConfig`` dumped to JSON)."""
    d = FoldRules()
    m = "mapping"
    return FoldRules(
        goal_reached_m=float(_get(policy, "exploration", "goal_reached_m", d.goal_reached_m)),
        cooldown_ticks=int(_get(policy, "verify", "cooldown", d.cooldown_ticks)),
        max_rounds=int(max_rounds),
        voxel_m=float(_get(policy, m, "voxel_m", d.voxel_m)),
        pixel_stride=int(_get(policy, m, "pixel_stride", d.pixel_stride)),
        min_pixels=int(_get(policy, m, "min_pixels", d.min_pixels)),
        obstacle_z_min_m=float(_get(policy, m, "obstacle_z_min_m", d.obstacle_z_min_m)),
        obstacle_z_max_m=float(_get(policy, m, "obstacle_z_max_m", d.obstacle_z_max_m)),
        robot_free_radius_m=float(_get(policy, m, "robot_free_radius_m", d.robot_free_radius_m)),
        trail_step_m=float(_get(policy, m, "trail_step_m", d.trail_step_m)),
        node_min_view_fraction=float(_get(policy, m, "node_min_view_fraction", d.node_min_view_fraction)),
        node_edge_radius_m=float(_get(policy, m, "node_edge_radius_m", d.node_edge_radius_m)),
        assoc_min_overlap=float(_get(policy, m, "assoc_min_overlap", d.assoc_min_overlap)),
        assoc_track_overlap=float(_get(policy, m, "assoc_track_overlap", d.assoc_track_overlap)),
        assoc_track_ticks=int(_get(policy, m, "assoc_track_ticks", d.assoc_track_ticks)),
        assoc_merge_overlap=float(_get(policy, m, "assoc_merge_overlap", d.assoc_merge_overlap)),
        assoc_merge_every=int(_get(policy, m, "assoc_merge_every", d.assoc_merge_every)),
        # absent from logs recorded before it: they fold as they ran, without it
        assoc_merge_inside=float(_get(policy, m, "assoc_merge_inside", 0.0)),
        assoc_merge_reach=int(_get(policy, m, "assoc_merge_reach", 1)),
        assoc_depth_band_m=float(_get(policy, m, "assoc_depth_band_m", d.assoc_depth_band_m)),
        # absent: the log predates tentative instances, and every detection counted at once
        assoc_confirm_obs=int(_get(policy, m, "assoc_confirm_obs", 1)),
        assoc_confirm_support=float(_get(policy, m, "assoc_confirm_support", 0.0)),
        assoc_min_score=float(_get(policy, m, "assoc_min_score", d.assoc_min_score)),
        # absent: the log predates trimmed boxes, which spanned every voxel
        assoc_trim=float(_get(policy, m, "assoc_trim", 0.0)),
        views=_get(policy, "team", "sharing", "shared") == "none",
        keep_rgb=_get(policy, "verify", "style", "structured") == "vln_game",
    )
