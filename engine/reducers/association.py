"""Association: detections without shared ids become the engine's instance set ``I_t``.

A robot's detector gives, per frame, a mask of *local* ids (a tracker's: stable for a
while, may switch, never shared between robots) with a label and a score each. Which
detections are one physical object is decided here, from 3-D evidence, deterministically:

1. **Back-projection.** Each detection's pixels (every ``pixel_stride``-th) are lifted to
   map-frame points and voxelized at ``voxel_m``; pixels far from the detection's
   median depth (a mask bleeding onto the background) are dropped first; a detection
   with fewer than ``min_pixels`` sampled pixels is ignored (a sliver says nothing).
2. **Candidates.** Existing instances whose box, grown by two voxels, meets the
   detection's box.
3. **Overlap.** The fraction of the detection's voxels that lie within one voxel (the
   26-neighbourhood) of a candidate's voxels — the nearest-point test of
   ConceptGraphs (Gu et al., 2024), on a voxel grid.
4. **Semantics.** The detection's label must be alike (``engine.vocabulary.similar``) to
   the candidate's category or to one of its votes.
5. **Decision.** The candidate with the highest overlap joins if the overlap reaches
   ``assoc_min_overlap`` — or only ``assoc_track_overlap`` when this robot's track (its
   local id) was on that candidate within ``assoc_track_ticks`` ticks: the tracker's
   word counts, but never against the geometry of a far object. Ties: the lower id.
   No candidate: a new instance with the next engine id. Detections are taken in an
   order fixed by geometry (their first voxel), never by their local ids.
6. **Votes.** The label adds its score to the instance's votes; the category is the
   vote winner (ties by name), so a mislabelled first sighting is outvoted later.
   The instance's box leaves out its stray voxels (:func:`robust_bounds`,
   ``assoc_trim``); its cache keeps them, for the overlap tests.
7. **Merge.** Every ``assoc_merge_every`` ticks and after each panorama, two instances
   whose labels are alike become one (the lower id survives) when the smaller's voxels
   lie within ``assoc_merge_reach`` voxels (two: 10 cm) of the other's by
   ``assoc_merge_overlap`` — or by ``assoc_min_overlap`` and the smaller's box lies
   ``assoc_merge_inside`` inside the other's. Two robots' views of one object sit apart
   by their drift (5-15 cm at ``realistic``): one voxel of reach, enough for a detection
   to join, left a tenth of the instances duplicated. Every reference to the other id —
   tracks, topology nodes, hypotheses, tasks — is renamed (:func:`rename`).
8. **Confirmation.** A new instance is *tentative*: detections join it as any other,
   but policies, the field and the verifier see only ``I_t`` (``MissionState.instances``),
   which it joins once enough views made it (:func:`supported`). A detector's false
   positive is one blob in one image; without this step every blob became an instance
   that a relation's clause could bind to.

Every loop runs over sorted keys: dict and set order never decide anything. Each
instance keeps what it absorbed (``sources``, ``merged``) and why (``why``), which
``corelnav inspect --timeline`` shows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from engine.events.base import CameraIntrinsics, Pose
from engine.events.types import Detection
from engine.reducers.geometry import backproject
from engine.reducers.rules import FoldRules
from engine.reducers.state import Hypothesis, InstanceRecord, MissionState, frozen_array
from engine.vocabulary import similar

#: voxel index offset so that keys pack into one int64 (21 bits per axis: ±52 km at 5 cm)
_OFF = 1 << 20
_SHIFT_X, _SHIFT_Y = 42, 21
_MASK21 = (1 << 21) - 1
#: how many "why" entries an instance keeps (the first joins of each track are the telling ones)
WHY_KEEP = 24


def _cube(reach: int) -> np.ndarray:
    """Key offsets of the voxels within ``reach`` voxels (Chebyshev) of a voxel, itself included."""
    r = range(-reach, reach + 1)
    return np.array([(dx << _SHIFT_X) + (dy << _SHIFT_Y) + dz for dx in r for dy in r for dz in r], dtype=np.int64)


#: the 26-neighbourhood and the voxel itself; ``_REACH[n]``: within ``n`` voxels
_NEIGHBOURS = _cube(1)
_REACH = {1: _NEIGHBOURS, 2: _cube(2), 3: _cube(3)}


def voxel_keys(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Sorted unique int64 keys of the voxels holding ``points``."""
    if points.shape[0] == 0:
        return np.zeros(0, np.int64)
    return np.unique(_codes(points, voxel_m))


def _codes(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """The int64 key of each point's voxel (unsorted, with repeats)."""
    k = np.floor(points.astype(np.float64) / voxel_m).astype(np.int64) + _OFF
    return (k[:, 0] << _SHIFT_X) + (k[:, 1] << _SHIFT_Y) + k[:, 2]


def keys_to_points(keys: np.ndarray, voxel_m: float) -> np.ndarray:
    """Voxel centres (float32, K x 3) of voxel keys."""
    kx = (keys >> _SHIFT_X) - _OFF
    ky = ((keys >> _SHIFT_Y) & _MASK21) - _OFF
    kz = (keys & _MASK21) - _OFF
    return ((np.stack([kx, ky, kz], axis=1).astype(np.float64) + 0.5) * voxel_m).astype(np.float32)


def voxelize(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Voxel centres (float32) of ``points``, in key order."""
    return keys_to_points(voxel_keys(points, voxel_m), voxel_m)


def overlap(new_keys: np.ndarray, old_keys: np.ndarray, reach: int = 1) -> float:
    """Fraction of ``new_keys`` voxels within ``reach`` voxels of ``old_keys`` (1: the 26-neighbourhood).

    A voxel that is itself in ``old_keys`` is near without probing its neighbours: an
    object seen again is mostly the voxels it was, so only the rest pay for the lookups.
    """
    offsets = _REACH[reach]
    if new_keys.size == 0 or old_keys.size == 0:
        return 0.0
    last = old_keys.size - 1
    same = old_keys[np.minimum(old_keys.searchsorted(new_keys), last)] == new_keys
    rest = new_keys[~same]
    near = int(same.sum())
    if rest.size:
        probe = (rest[:, None] + offsets[None, :]).ravel()
        hit = old_keys[np.minimum(old_keys.searchsorted(probe), last)] == probe
        near += int(hit.reshape(rest.size, offsets.size).any(axis=1).sum())
    return near / new_keys.size


def surface_bounds(points: np.ndarray, voxel_m: float) -> tuple[float, float, float, float, float, float]:
    """Bounds of the surfaces behind voxel centres: half a voxel beyond the centres' box.

    Without it every observed box is up to a voxel too small, and relations decided at a
    tolerance of a few centimetres (``under``: a lamp on a nightstand beside a bed) flip.
    """
    b = InstanceRecord.bounds_of(points)
    h = voxel_m / 2.0
    return (b[0] - h, b[1] - h, b[2] - h, b[3] + h, b[4] + h, b[5] + h)


def robust_bounds(points: np.ndarray, voxel_m: float, trim: float) -> tuple[float, float, float, float, float, float]:
    """The box of an instance's surfaces without its stray voxels.

    Per axis, the ``k``-th smallest and ``k``-th largest voxel centre, ``k = floor(trim * K)``
    of the ``K`` voxels, grown by half a voxel (:func:`surface_bounds`). A bleeding mask,
    depth noise and pose drift leave a thin scatter of voxels around an object; one of
    them moved a table's box 0.4 m past its edge, so a robot stopped 1.2 m from it
    believing it was inside the 1.0 m success distance. An object's own faces are dense
    (a 5 cm slab of a box's face holds far more than ``trim`` of its voxels), so its
    extreme slabs stay in; with fewer than ``1 / trim`` voxels nothing is left out.
    """
    n = int(points.shape[0])
    k = int(trim * n)
    if k <= 0:
        return surface_bounds(points, voxel_m)
    q = np.partition(points, (k, n - 1 - k), axis=0)  # one pass for both order statistics
    lo, hi = q[k].astype(np.float64), q[n - 1 - k].astype(np.float64)
    h = voxel_m / 2.0
    return (float(lo[0]) - h, float(lo[1]) - h, float(lo[2]) - h, float(hi[0]) + h, float(hi[1]) + h, float(hi[2]) + h)


def box_inside(small: Sequence[float], large: Sequence[float]) -> float:
    """The fraction of box ``small``'s volume inside box ``large`` (boxes as 6-tuples)."""
    vol = inter = 1.0
    for ax in range(3):
        lo, hi = small[ax], small[ax + 3]
        vol *= max(hi - lo, 0.0)
        inter *= max(min(hi, large[ax + 3]) - max(lo, large[ax]), 0.0)
    return inter / vol if vol > 0.0 else 0.0


def _depth_inliers(depth_m: np.ndarray, rules: FoldRules) -> np.ndarray:
    """Pixels of one detection whose depth is near the detection's median depth.

    A mask that bleeds past an object's silhouette puts the wall or floor behind it into
    the detection; those pixels lie far from the object's own depths. The band is
    ``max(assoc_depth_band_m, 3 * 1.4826 * MAD)`` around the median (a robust 3 sigma),
    so the natural depth spread of a large, obliquely seen object stays in. (The step
    ConceptGraphs does with DBSCAN on each detection's cloud, cheaper.)
    """
    med = float(np.median(depth_m))
    mad = float(np.median(np.abs(depth_m - med)))
    band = max(rules.assoc_depth_band_m, 3.0 * 1.4826 * mad)
    return np.abs(depth_m - med) <= band


def _look(points: np.ndarray, pose: Pose) -> tuple[float, float, int]:
    """The planar unit vector from a detection's centroid to the camera (one view of ``seen_from``)."""
    n = np.intp(points.shape[0])
    # ndarray.mean's own arithmetic (numpy/_core/_methods.py: _mean), without its overhead
    sx, sy = np.add.reduce(points[:, 0]), np.add.reduce(points[:, 1])
    cx, cy = float(sx.dtype.type(sx / n)), float(sy.dtype.type(sy / n))
    dx, dy = pose.x - cx, pose.y - cy
    d = math.hypot(dx, dy)
    if d < 1e-6:
        return (0.0, 0.0, 0)
    return (round(dx / d, 6), round(dy / d, 6), 1)


def _add_look(a: tuple[float, float, int], b: tuple[float, float, int]) -> tuple[float, float, int]:
    return (round(a[0] + b[0], 6), round(a[1] + b[1], 6), a[2] + b[2])


def _vote_winner(votes: dict[str, float]) -> str:
    return min(votes, key=lambda c: (-round(votes[c], 9), c))


def _alike(label: str, inst: InstanceRecord) -> bool:
    return similar(label, inst.category) or any(similar(label, c) for c, _ in inst.votes)


def _keys_of(inst: InstanceRecord, voxel_m: float, cache: dict[int, np.ndarray]) -> np.ndarray:
    if inst.keys is not None:
        return inst.keys
    k = cache.get(inst.id)
    if k is None:
        k = voxel_keys(inst.points, voxel_m)
        cache[inst.id] = k
    return k


def _add_why(inst: InstanceRecord, entry: tuple[int, str, int, str]) -> tuple[tuple[int, str, int, str], ...]:
    if len(inst.why) >= WHY_KEEP:
        return inst.why
    return (*inst.why, entry)


@dataclass(frozen=True)
class Associated:
    """The instance set after one view, and which instance each local id joined."""

    instances: dict[int, InstanceRecord]
    tracks: dict[tuple[str, int], tuple[int, int]]
    next_instance: int
    #: local detection id -> instance id, for the detections that were used
    joined: dict[int, int]


def associate(
    instances: dict[int, InstanceRecord],
    tracks: dict[tuple[str, int], tuple[int, int]],
    next_instance: int,
    depth_mm: np.ndarray,
    mask: np.ndarray,
    detections: Sequence[Detection],
    camera: CameraIntrinsics,
    pose: Pose,
    robot: str,
    tick: int,
    rules: FoldRules,
) -> Associated:
    """Fold one view's detections into the instance set (steps 1-6 above); inputs untouched."""
    voxel = rules.voxel_m
    low = [d.id for d in detections if d.score < rules.assoc_min_score]
    if low:  # a detection the detector was unsure of is background (``mapping.assoc_min_score``)
        mask = np.where(np.isin(mask, np.asarray(low, mask.dtype)), np.zeros((), mask.dtype), mask)
        detections = [d for d in detections if d.score >= rules.assoc_min_score]
    views = _views(depth_mm, mask, detections, camera, pose, rules)
    if views is None:
        return Associated(instances, tracks, next_instance, {})
    # Geometry decides the order (the first voxel's key, then the label): a detector's
    # ids never change which instance is made first, or which id it gets.
    views.sort(key=lambda v: (v[0], v[1], v[2]))
    out = dict(instances)
    new_tracks = dict(tracks)
    joined: dict[int, int] = {}
    cache: dict[int, np.ndarray] = {}
    margin = 2.0 * voxel
    ids_arr, lo_arr, hi_arr = _bounds_table(out)
    for _first, _label, lid, count, det, keys, new_pts, box in views:
        look = _look(new_pts, pose)
        track = new_tracks.get((robot, lid))
        tracked = track[0] if track is not None and tick - track[1] <= rules.assoc_track_ticks else None
        best: tuple[float, int] | None = None
        how = ""
        unchanged = False
        near = _meeting(ids_arr, lo_arr, hi_arr, box, margin)
        for iid in near:  # ascending: on equal scores the lower id stays
            inst = out[iid]
            if not _alike(det.category, inst):
                continue
            ov = overlap(keys, _keys_of(inst, voxel, cache))
            need = rules.assoc_track_overlap if iid == tracked else rules.assoc_min_overlap
            if ov < need or ov <= 0.0:
                continue
            score = ov + (1.0 if iid == tracked else 0.0)  # the tracker's word breaks near-ties
            if best is None or score > best[0]:
                best = (score, iid)
                how = f"track, overlap {ov:.2f}" if iid == tracked else f"overlap {ov:.2f}"
        if best is None:
            gid = next_instance
            next_instance += 1
            rec = InstanceRecord(
                id=gid,
                category=det.category,
                points=frozen_array(new_pts),
                n_obs=1,
                first_tick=tick,
                last_tick=tick,
                observers=frozenset({robot}),
                pixels=count,
                bounds=robust_bounds(new_pts, voxel, rules.assoc_trim),
                votes=((det.category, round(det.score, 6)),),
                sources=((robot, lid, tick, tick),),
                why=((tick, robot, lid, "new"),),
                keys=frozen_array(keys),
                seen_from=look,
            )
            cache[gid] = keys
        else:
            gid = best[1]
            old = out[gid]
            old_keys = _keys_of(old, voxel, cache)
            merged_keys, merged_pts = _union(old, old_keys, keys, new_pts, voxel)
            # A view that adds no voxel (an object seen again from nearly where it was, 4 in
            # 10 joins) leaves the points, and so their trimmed box, as they were: every
            # record association makes has ``bounds == robust_bounds(points)``
            unchanged = merged_keys is old_keys and merged_pts is old.points and old.keys is not None and old.bounds is not None
            votes = dict(old.votes)
            votes[det.category] = round(votes.get(det.category, 0.0) + det.score, 6)
            srcs = {(r, li): (f, la) for r, li, f, la in old.sources}
            fresh_track = (robot, lid) not in srcs
            first = srcs.get((robot, lid), (tick, tick))[0]
            srcs[(robot, lid)] = (first, tick)
            rec = replace(
                old,
                category=_vote_winner(votes),
                points=old.points if unchanged else frozen_array(merged_pts),
                n_obs=old.n_obs + 1,
                last_tick=tick,
                observers=old.observers | {robot},
                pixels=old.pixels + count,
                bounds=old.bounds if unchanged else robust_bounds(merged_pts, voxel, rules.assoc_trim),
                votes=tuple(sorted(votes.items())),
                sources=tuple(sorted((r, li, f, la) for (r, li), (f, la) in srcs.items())),
                why=_add_why(old, (tick, robot, lid, how)) if fresh_track else old.why,
                keys=old.keys if unchanged else frozen_array(merged_keys),
                seen_from=_add_look(old.seen_from, look),
            )
            cache[gid] = merged_keys
        out[gid] = rec
        new_tracks[(robot, lid)] = (gid, tick)
        joined[lid] = gid
        if not unchanged:  # an unchanged box leaves its row as it is
            ids_arr, lo_arr, hi_arr = _with_row(ids_arr, lo_arr, hi_arr, gid, rec)
    return Associated(out, new_tracks, next_instance, joined)


#: one detection ready to join: (first voxel key, label, local id, sampled pixels, the
#: detection, its sorted voxel keys, their centres, its surface box)
_View = tuple[int, str, int, int, Detection, np.ndarray, np.ndarray, tuple[float, float, float, float, float, float]]


def _views(
    depth_mm: np.ndarray,
    mask: np.ndarray,
    detections: Sequence[Detection],
    camera: CameraIntrinsics,
    pose: Pose,
    rules: FoldRules,
) -> list[_View] | None:
    """Steps 1's back-projection and depth filter for every detection of a frame at once.

    The same numbers as filtering and voxelizing each detection on its own
    (:func:`_depth_inliers`, :func:`voxel_keys`), computed with a few sorts over the
    frame instead of a dozen small calls per detection. ``None``: no detection in view.
    """
    stride, voxel = rules.pixel_stride, rules.voxel_m
    by_id = {d.id: d for d in detections}
    sub = mask[::stride, ::stride]
    present, counts = np.unique(sub[sub != 0], return_counts=True)
    if present.size == 0:
        return None
    pts, pix = backproject(depth_mm, camera, pose, mask=mask != 0, stride=stride)
    pix_ids = mask[pix[:, 0], pix[:, 1]]
    if pix_ids.size == 0:  # in view, but no valid depth
        return []
    # one sort groups the pixels by local id and orders each group by depth
    depth = depth_mm[pix[:, 0], pix[:, 1]].astype(np.float64) / 1000.0
    order = np.lexsort((depth, pix_ids))
    gids, pts, depth = pix_ids[order], pts[order], depth[order]
    starts = np.flatnonzero(np.r_[True, gids[1:] != gids[:-1]])
    ends = np.r_[starts[1:], gids.size].astype(np.int64)
    sizes = ends - starts
    # the median depth and the median absolute deviation of each group (np.median's numbers)
    med = (depth[starts + (sizes - 1) // 2] + depth[starts + sizes // 2]) / 2.0
    member = np.repeat(np.arange(starts.size), sizes)
    dev = np.abs(depth - med[member])
    dev_sorted = dev[np.lexsort((dev, member))]
    mad = (dev_sorted[starts + (sizes - 1) // 2] + dev_sorted[starts + sizes // 2]) / 2.0
    band = np.maximum(rules.assoc_depth_band_m, 3.0 * 1.4826 * mad)
    keep = dev <= band[member]
    # voxel keys of the kept points, sorted and unique within each group
    codes = _codes(pts[keep], voxel)
    kept_member = member[keep]
    o = np.lexsort((codes, kept_member))
    codes, kept_member = codes[o], kept_member[o]
    first = np.r_[True, (codes[1:] != codes[:-1]) | (kept_member[1:] != kept_member[:-1])] if codes.size else np.zeros(0, bool)
    codes, kept_member = codes[first], kept_member[first]
    kept_n = np.bincount(member[keep], minlength=starts.size)
    key_lo = np.searchsorted(kept_member, np.arange(starts.size), side="left")
    key_hi = np.searchsorted(kept_member, np.arange(starts.size), side="right")
    centres = keys_to_points(codes, voxel)
    # each group's surface box (surface_bounds of its centres; min and max are exact, so
    # one reduction over the frame gives the same numbers)
    h = voxel / 2.0
    lo_g, hi_g = np.zeros((starts.size, 3)), np.zeros((starts.size, 3))
    filled = key_hi > key_lo
    if filled.any():
        at = key_lo[filled]
        lo_g[filled] = np.minimum.reduceat(centres, at, axis=0)
        hi_g[filled] = np.maximum.reduceat(centres, at, axis=0)
    boxes = np.concatenate([lo_g - h, hi_g + h], axis=1).tolist()
    where = {int(gids[s]): g for g, s in enumerate(starts.tolist())}
    views: list[_View] = []
    for lid, count in zip(present.tolist(), counts.tolist(), strict=True):
        det = by_id.get(int(lid))
        g = where.get(int(lid))
        if det is None or count < rules.min_pixels or g is None:
            continue
        if int(kept_n[g]) < rules.min_pixels:
            continue
        keys = codes[key_lo[g] : key_hi[g]]
        c = centres[key_lo[g] : key_hi[g]]
        b = boxes[g]
        views.append((int(keys[0]), det.category, int(lid), int(count), det, keys, c, (b[0], b[1], b[2], b[3], b[4], b[5])))
    return views


def _union(
    old: InstanceRecord, old_keys: np.ndarray, keys: np.ndarray, pts: np.ndarray, voxel_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sorted keys of ``old`` joined by a detection's ``keys``, and their voxel centres.

    ``np.union1d`` and :func:`keys_to_points` of the union, without re-sorting and
    re-computing an instance's thousands of voxels for the few a view adds: the new keys
    are inserted where they sort. (A record's ``points`` are the centres of its ``keys``
    wherever association made it; a record without keys takes the long way.)
    """
    idx = old_keys.searchsorted(keys)
    known = np.zeros(keys.size, bool)
    inside = idx < old_keys.size
    known[inside] = old_keys[idx[inside]] == keys[inside]
    aligned = old.keys is not None and old.points.shape[0] == old_keys.size
    if known.all():
        return old_keys, (old.points if aligned else keys_to_points(old_keys, voxel_m))
    fresh = ~known
    at = idx[fresh] + np.arange(int(fresh.sum()))  # where each new key lands in the union
    is_new = np.zeros(old_keys.size + at.size, bool)
    is_new[at] = True
    merged = np.empty(is_new.size, np.int64)
    merged[at], merged[~is_new] = keys[fresh], old_keys
    if not aligned:
        return merged, keys_to_points(merged, voxel_m)
    merged_pts = np.empty((is_new.size, 3), np.float32)
    merged_pts[at], merged_pts[~is_new] = pts[fresh], old.points
    return merged, merged_pts

def _bounds_table(instances: dict[int, InstanceRecord]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ids (ascending) and their box corners as arrays, for vectorized candidate search."""
    ids = sorted(i for i, r in instances.items() if r.bounds is not None)
    if not ids:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    b = np.array([instances[i].bounds for i in ids], dtype=np.float64)
    return np.array(ids, np.int64), b[:, :3], b[:, 3:]


def _with_row(ids: np.ndarray, lo: np.ndarray, hi: np.ndarray, gid: int, rec: InstanceRecord) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The table with ``gid``'s box updated, or appended (new ids are the largest)."""
    assert rec.bounds is not None
    b = np.array(rec.bounds, dtype=np.float64)
    k = int(np.searchsorted(ids, gid))
    if k < ids.size and ids[k] == gid:  # the table is the caller's own: updated in place
        lo[k], hi[k] = b[:3], b[3:]
        return ids, lo, hi
    return np.insert(ids, k, gid), np.insert(lo, k, b[:3], axis=0), np.insert(hi, k, b[3:], axis=0)


def _meeting(ids: np.ndarray, lo: np.ndarray, hi: np.ndarray, box: tuple[float, ...], margin: float) -> list[int]:
    """Ids (ascending) of the boxes that meet ``box`` grown by ``margin``."""
    if ids.size == 0:
        return []
    b = np.array(box)
    ok = ((lo <= b[3:] + margin) & (b[:3] - margin <= hi)).all(axis=1)
    return ids[ok].tolist()


def merge_pass(
    instances: dict[int, InstanceRecord], rules: FoldRules, tick: int
) -> tuple[dict[int, InstanceRecord], dict[int, int]]:
    """Merge instances that turn out to be one (step 7); returns the set and old -> new ids."""
    voxel = rules.voxel_m
    out = dict(instances)
    renamed: dict[int, int] = {}
    cache: dict[int, np.ndarray] = {}
    changed = True
    while changed:
        changed = False
        ids_arr, lo_arr, hi_arr = _bounds_table(out)
        for a in [int(i) for i in ids_arr]:
            ia = out.get(a)
            if ia is None or ia.bounds is None:
                continue
            for b in _meeting(ids_arr, lo_arr, hi_arr, ia.bounds, voxel):
                if b <= a:
                    continue
                ib = out.get(b)
                if ib is None:  # merged away earlier in this pass
                    continue
                if not (_alike(ia.category, ib) or _alike(ib.category, ia)):
                    continue
                ka, kb = _keys_of(ia, voxel, cache), _keys_of(ib, voxel, cache)
                a_small = ka.size <= kb.size
                small, large = (ka, kb) if a_small else (kb, ka)
                ov = overlap(small, large, rules.assoc_merge_reach)
                how = f"overlap {ov:.2f}"
                if ov < rules.assoc_merge_overlap:
                    if rules.assoc_merge_inside <= 0.0 or ov < rules.assoc_min_overlap:
                        continue
                    assert ia.bounds is not None and ib.bounds is not None
                    inside = box_inside(*((ia.bounds, ib.bounds) if a_small else (ib.bounds, ia.bounds)))
                    if inside < rules.assoc_merge_inside:
                        continue
                    how += f", box {inside:.2f} inside"
                union = np.union1d(ka, kb)
                ia = _absorb(ia, ib, union, rules, tick, how)
                cache[a] = union
                out[a] = ia
                del out[b]
                renamed[b] = a
                changed = True
    for old in sorted(renamed):  # chains (c -> b -> a) resolve to the survivor
        new = renamed[old]
        while new in renamed:
            new = renamed[new]
        renamed[old] = new
    return out, renamed


def _absorb(a: InstanceRecord, b: InstanceRecord, keys: np.ndarray, rules: FoldRules, tick: int, how: str) -> InstanceRecord:
    votes = dict(a.votes)
    for c, w in b.votes:
        votes[c] = round(votes.get(c, 0.0) + w, 6)
    srcs: dict[tuple[str, int], tuple[int, int]] = {}
    for r, li, f, la in (*a.sources, *b.sources):
        old = srcs.get((r, li))
        srcs[(r, li)] = (min(f, old[0]), max(la, old[1])) if old else (f, la)
    pts = keys_to_points(keys, rules.voxel_m)
    return replace(
        a,
        category=_vote_winner(votes),
        points=frozen_array(pts),
        n_obs=a.n_obs + b.n_obs,
        first_tick=min(a.first_tick, b.first_tick),
        last_tick=max(a.last_tick, b.last_tick),
        observers=a.observers | b.observers,
        pixels=a.pixels + b.pixels,
        bounds=robust_bounds(pts, rules.voxel_m, rules.assoc_trim),
        votes=tuple(sorted(votes.items())),
        sources=tuple(sorted((r, li, f, la) for (r, li), (f, la) in srcs.items())),
        merged=tuple(sorted({*a.merged, b.id, *b.merged})),
        why=_add_why(a, (tick, "engine", b.id, f"merged #{b.id}: {how}")),
        keys=frozen_array(keys),
        seen_from=_add_look(a.seen_from, b.seen_from),
    )


_STATUS_RANK = {"verified": 3, "uncertain": 2, "candidate": 1, "rejected": 0}


def rename(state: MissionState, renamed: dict[int, int]) -> MissionState:
    """Every reference to a merged-away instance id now names its survivor."""
    if not renamed:
        return state

    def r(i: int) -> int:
        return renamed.get(i, i)

    tracks = {k: (r(g), t) for k, (g, t) in state.tracks.items()}
    nodes = []
    for n in state.topology.nodes:
        if not any(i in renamed for i in n.visible):
            nodes.append(n)
            continue
        sectors: dict[int, set[int]] = {}
        for iid, yaws in n.sectors:
            sectors.setdefault(r(iid), set()).update(yaws)
        points: dict[int, list[np.ndarray]] = {}
        for iid, pts in n.points:
            points.setdefault(r(iid), []).append(pts)
        nodes.append(
            replace(
                n,
                visible=frozenset(r(i) for i in n.visible),
                sectors=tuple(sorted((i, tuple(sorted(y))) for i, y in sectors.items())),
                points=tuple((i, p[0] if len(p) == 1 else frozen_array(np.unique(np.concatenate(p), axis=0))) for i, p in sorted(points.items())),
            )
        )
    hyps: dict[tuple[str, int], Hypothesis] = {}
    for h in state.hypotheses:
        h2 = replace(h, target_id=r(h.target_id))
        other = hyps.get(h2.key)
        if other is None:
            hyps[h2.key] = h2
            continue
        keep, drop = (other, h2) if _STATUS_RANK[other.status] >= _STATUS_RANK[h2.status] else (h2, other)
        hyps[h2.key] = replace(
            keep,
            nodes=tuple(dict.fromkeys((*keep.nodes, *drop.nodes))),
            sectors=tuple(sorted(set(keep.sectors) | set(drop.sectors))),
            in_flight=keep.in_flight or drop.in_flight,
        )
    tasks = tuple(replace(t, instance=r(t.instance)) if t.instance is not None else t for t in state.tasks)
    topo = replace(state.topology, nodes=tuple(nodes))
    first: dict[int, tuple[int, np.ndarray]] = {}
    for iid, seen in sorted(state.first_rgb.items()):
        k = r(iid)
        if k not in first or seen[0] < first[k][0]:
            first[k] = seen
    return replace(state, tracks=tracks, topology=topo, hypotheses=tuple(hyps.values()), tasks=tasks, first_rgb=first)


def supported(rec: InstanceRecord, rules: FoldRules) -> bool:
    """Step 8: a tentative instance is confirmed (joins ``I_t``) once enough views made it.

    ``n_obs >= assoc_confirm_obs`` and the summed detection scores ``>= assoc_confirm_support``:
    a false positive is one blob in one image, a real object is detected again from the
    next frame or the next panorama view.
    """
    return rec.n_obs >= rules.assoc_confirm_obs and sum(w for _, w in rec.votes) >= rules.assoc_confirm_support


def _split(
    pool: dict[int, InstanceRecord], confirmed: set[int], rules: FoldRules, tick: int
) -> tuple[dict[int, InstanceRecord], dict[int, InstanceRecord]]:
    """``pool`` as (confirmed ``I_t``, tentative); once confirmed, an instance stays so."""
    instances: dict[int, InstanceRecord] = {}
    tentative: dict[int, InstanceRecord] = {}
    for iid in sorted(pool):
        rec = pool[iid]
        if iid in confirmed:
            instances[iid] = rec
        elif supported(rec, rules):
            support = sum(w for _, w in rec.votes)
            instances[iid] = replace(rec, why=_add_why(rec, (tick, "engine", 0, f"confirmed: {rec.n_obs} views, support {support:.2f}")))
        else:
            tentative[iid] = rec
    return instances, tentative


def fold_view(
    state: MissionState,
    depth_mm: np.ndarray,
    mask: np.ndarray,
    detections: Sequence[Detection],
    camera: CameraIntrinsics,
    pose: Pose,
    robot: str,
    tick: int,
) -> tuple[MissionState, dict[int, int]]:
    """:func:`associate` on a state (over ``I_t`` and the tentative instances alike), then
    step 8; returns it and the view's local id -> instance id."""
    pool = {**state.instances, **state.tentative}
    a = associate(pool, state.tracks, state.next_instance, depth_mm, mask, detections, camera, pose, robot, tick, state.rules)
    instances, tentative = _split(a.instances, set(state.instances), state.rules, tick)
    return replace(state, instances=instances, tentative=tentative, tracks=a.tracks, next_instance=a.next_instance), a.joined


def with_first_rgb(state: MissionState, joined: dict[int, int], tick: int, rgb: np.ndarray | None) -> MissionState:
    """Keep ``rgb`` as the first frame of every instance of ``joined`` that has none yet
    (``rules.keep_rgb`` only: VLN-Game's candidate image)."""
    if not state.rules.keep_rgb or rgb is None:
        return state
    new = sorted({iid for iid in joined.values() if iid not in state.first_rgb})
    if not new:
        return state
    return replace(state, first_rgb={**state.first_rgb, **{iid: (tick, rgb) for iid in new}})


def merge_due(state: MissionState, tick: int) -> bool:
    """The periodic merge runs once at every ``assoc_merge_every``-th tick."""
    return tick % state.rules.assoc_merge_every == 0 and state.merged_tick != tick


def merge_now(state: MissionState, tick: int) -> MissionState:
    """Run :func:`merge_pass` and rename every reference to the merged-away ids.

    A survivor is confirmed when it or any instance it absorbed was, or once the
    union is supported (step 8)."""
    pool = {**state.instances, **state.tentative}
    instances, renamed = merge_pass(pool, state.rules, tick)
    state = replace(state, merged_tick=tick)
    if not renamed:
        return state
    confirmed = {renamed.get(i, i) for i in state.instances}
    kept, tentative = _split(instances, confirmed, state.rules, tick)
    return rename(replace(state, instances=kept, tentative=tentative), renamed)


__all__ = [
    "Associated",
    "associate",
    "fold_view",
    "keys_to_points",
    "merge_due",
    "merge_now",
    "merge_pass",
    "overlap",
    "rename",
    "robust_bounds",
    "supported",
    "surface_bounds",
    "voxel_keys",
    "voxelize",
]
