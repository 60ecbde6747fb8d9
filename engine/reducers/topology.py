"""Topology nodes from panoramas (``G_t``): pose, visible set ``I_n``, sectors, text.

In the simulator the node's text — what the node embedding ``e_n`` embeds — is the
list of categories visible in its panorama, most prominent first: no image-text model
ships offline, so ``e_n = E_txt(text)`` stands in for the paper's ``E_img(Pi_n)``.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from engine.events.types import PanoramaCaptured
from engine.reducers.association import fold_view, merge_now, with_first_rgb
from engine.reducers.occupancy import fold_frames
from engine.reducers.state import MissionState, Topology, TopoNode, frozen_array


def node_text(categories: list[str]) -> str:
    return "a place with " + ", ".join(categories) if categories else "an empty place"


def on_panorama(state: MissionState, e: PanoramaCaptured) -> MissionState:
    """A node ``n``; an instance is visible from it (in ``I_n``) when its detections
    cover at least ``rules.node_min_view_fraction`` of a view; nodes within
    ``rules.node_edge_radius_m`` are joined. The node's text lists what was *detected*
    there (each instance under the label its detections here carried most pixels for),
    so ``e_n`` embeds the detector's view, not the world's truth."""
    rules = state.rules
    robot = state.robot(e.robot)
    pixel_total: dict[int, int] = {}
    sectors: dict[int, set[int]] = {}
    label_px: dict[int, dict[str, int]] = {}
    frames = []
    s = state
    for view in e.views:
        view_pose = e.pose.model_copy(update={"yaw": view.yaw})
        frames.append((view.depth, e.camera, view_pose))
        s, joined = fold_view(s, view.depth, view.mask, view.detections, e.camera, view_pose, e.robot, e.tick)
        s = with_first_rgb(s, joined, e.tick, view.rgb)
        labels = {d.id: d.category for d in view.detections}
        ids, counts = np.unique(view.mask[view.mask != 0], return_counts=True)
        min_px = rules.node_min_view_fraction * view.mask.size
        for lid, c in zip(ids.tolist(), counts.tolist(), strict=True):
            gid = joined.get(int(lid))
            if gid is None or c < min_px:
                continue
            pixel_total[gid] = pixel_total.get(gid, 0) + c
            sectors.setdefault(gid, set()).add(int(round(math.degrees(view.yaw))) % 360)
            per = label_px.setdefault(gid, {})
            per[labels[int(lid)]] = per.get(labels[int(lid)], 0) + c
    cats = {gid: min(per, key=lambda c: (-per[c], c)) for gid, per in label_px.items()}
    occ = state.occupancy
    if occ is not None:
        occ = fold_frames(occ, frames, robot.index, rules)
    by_cat: dict[str, int] = {}
    for iid, px in pixel_total.items():
        by_cat[cats[iid]] = by_cat.get(cats[iid], 0) + px
    ordered = sorted(by_cat, key=lambda c: (-by_cat[c], c))
    nid = len(state.topology.nodes)
    node = TopoNode(
        id=nid,
        robot=e.robot,
        tick=e.tick,
        pose=e.pose,
        visible=frozenset(pixel_total),
        categories=tuple(ordered),
        sectors=tuple(sorted((iid, tuple(sorted(yaws))) for iid, yaws in sectors.items())),
        text=node_text(ordered),
    )
    edges = set(state.topology.edges)
    prev = [n for n in state.topology.nodes if n.robot == e.robot]
    if prev:
        edges.add((prev[-1].id, nid))
    for n in state.topology.nodes:
        if n.pose.distance(e.pose) <= rules.node_edge_radius_m:
            edges.add((n.id, nid))
    topo = Topology(nodes=(*state.topology.nodes, node), edges=frozenset(edges))
    robot = replace(robot, pose=e.pose, last_panorama_tick=e.tick)
    s = merge_now(replace(s.with_robot(robot), topology=topo, occupancy=occ), e.tick)
    # E_n: the node's instances as this panorama (and the merge it triggered) left them
    made = s.topology.nodes[nid]
    records = {**s.tentative, **s.instances}
    points = tuple((iid, frozen_array(records[iid].core_points)) for iid in sorted(made.visible) if iid in records)
    nodes = (*s.topology.nodes[:nid], replace(made, points=points), *s.topology.nodes[nid + 1 :])
    return replace(s, topology=replace(s.topology, nodes=nodes))
