"""The task-conditioned spatial-semantic field ``H^tau`` (Eq. 2) and proposal scores.

Eq. 2::

    a^tau_{n,j} = lambda_n cos(e_tau, e_n) + lambda_o cos(e_tau, e_j)
    H^tau(x)    = 1(x in X_free) max_{n, j : iota_j in I_n} [a^tau_{n,j}]_+ kappa_sigma(x, x_j)
    kappa_sigma(x, x_j) = exp(-||x - x_j||^2 / (2 sigma^2))

with ``e_tau = E_txt(q_tau)`` (the full instruction text), ``e_n`` the node embedding
(looked up under the node's ``TopoNode.text``), ``e_j = E_txt(d_j)`` the embedding of the
instance description ``d_j`` (category plus nearby observed categories) and ``x_j`` the
instance centre. The proposal score is ``s^tau_n = cos(E_txt(c_tar), e_n)``.

Embeddings come from ``state.models.embeddings`` (text -> vector). A missing vector is
unavailable and contributes 0 to its cosine term; ``field_texts`` lists every text the
composing policy must have embedded (it requests the missing ones via the gateway).

Extension (documented choice): an instance seen in frames but in no node's ``I_n`` yet
gets ``a_j = lambda_o cos(e_tau, e_j)`` (its node term is unavailable), so the field
guides exploration before the first panorama near it.
"""

from __future__ import annotations

import math

import numpy as np

from engine.events.types import TaskSpec
from engine.policies.config import FieldConfig
from engine.reducers.state import FREE, InstanceRecord, MissionState, TaskState

TaskLike = TaskState | TaskSpec


def _spec(task: TaskLike) -> TaskSpec:
    return task.spec if isinstance(task, TaskState) else task


#: ``cos(a, b)`` of read-only vectors (recorded embeddings) by the identity of both; each
#: entry holds its two arrays, so an id is never reused while it is kept
_COSINES: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, float]] = {}
_COSINES_KEPT = 4096


def cosine(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """``cos(a, b)``; 0 when either vector is unavailable or zero.

    Why remembered: Eq. 2's compatibilities compare every task with every node and
    instance text on every policy call, and the recorded embeddings are the same
    read-only arrays from call to call; a pair of writable arrays is computed each time.
    """
    if a is None or b is None:
        return 0.0
    if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)) or a.flags.writeable or b.flags.writeable:
        return _cosine(a, b)
    key = (id(a), id(b))
    got = _COSINES.get(key)
    if got is not None and got[0] is a and got[1] is b:
        return got[2]
    value = _cosine(a, b)
    if len(_COSINES) >= _COSINES_KEPT:
        _COSINES.clear()
    _COSINES[key] = (a, b, value)
    return value


def _cosine(a: np.ndarray, b: np.ndarray) -> float:
    a64 = np.asarray(a, dtype=np.float64).reshape(-1)
    b64 = np.asarray(b, dtype=np.float64).reshape(-1)
    na = float(np.linalg.norm(a64))
    nb = float(np.linalg.norm(b64))
    if na == 0.0 or nb == 0.0 or a64.shape != b64.shape:
        return 0.0
    return float(np.dot(a64, b64) / (na * nb))


def embedding(state: MissionState, text: str) -> np.ndarray | None:
    """The recorded embedding of ``text`` or ``None``."""
    return state.models.embeddings.get(text)


def instance_xy(state: MissionState, inst_id: int) -> tuple[float, float]:
    """``x_j``: the planar centre of instance ``inst_id``."""
    c = state.instances[inst_id].center
    return (c[0], c[1])


#: the last few ``instance_descriptions`` results: (instances dict, its items, radius, most, texts)
_DESCRIPTIONS: list[tuple[dict[int, InstanceRecord], tuple[tuple[int, InstanceRecord], ...], float, int, dict[int, str]]] = []
_DESCRIPTIONS_KEPT = 4


def instance_descriptions(state: MissionState, radius: float = 2.0, most: int = 3) -> dict[int, str]:
    """``d_j`` for every instance (see :func:`_describe`), remembered for the last few states.

    Why: one policy call asks for them several times (the embeddings stage, then the
    field of every open task), and the rounds of a tick share their instances; the
    pairwise distances and sorts are most of a cheap tick's cost. A result is reused
    only for the very same instance records (identity of the dict and of every record,
    which are immutable), so it is always what :func:`_describe` returns.
    """
    inst = state.instances
    items = tuple(inst.items())
    for held, held_items, r, m, out in _DESCRIPTIONS:
        if held is inst and r == radius and m == most and _same_items(held_items, items):
            return dict(out)
    out = _describe(state, radius, most)
    _DESCRIPTIONS.insert(0, (inst, items, radius, most, out))
    del _DESCRIPTIONS[_DESCRIPTIONS_KEPT:]
    return dict(out)


def _same_items(a: tuple[tuple[int, InstanceRecord], ...], b: tuple[tuple[int, InstanceRecord], ...]) -> bool:
    return len(a) == len(b) and all(ka == kb and ra is rb for (ka, ra), (kb, rb) in zip(a, b, strict=True))


def _describe(state: MissionState, radius: float, most: int) -> dict[int, str]:
    """``d_j`` for every instance: ``"<category> near <c1>, <c2>"`` (one pass, vectorized).

    Nearby = the ``most`` nearest other categories among instances whose planar centre
    lies within ``radius`` m (by distance, ties by category; own category excluded), then
    named in alphabetical order; just the category when nothing is near. Why canonical:
    every distinct text is one embedding request, and under a noisy detector neighbours'
    distances and labels shift every tick; a bounded, ordered set keeps the texts (and
    the embedder's work) few without losing what is near.
    """
    ids = sorted(state.instances)
    if not ids:
        return {}
    cats = [state.instances[j].category for j in ids]
    xy = np.array([instance_xy(state, j) for j in ids], dtype=np.float64)
    dist = np.round(np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1]), 6)
    # every (instance, neighbour) pair within the radius and of another category, ordered
    # by instance, then distance, then category name (its rank among the names: the order
    # of sorting (distance, name) pairs), all pairs in one sort
    names_sorted = sorted(set(cats))
    rank = np.array([names_sorted.index(c) for c in cats], dtype=np.int64)
    ii, kk = np.nonzero((dist <= radius) & (rank[:, None] != rank[None, :]))
    order = np.lexsort((rank[kk], dist[ii, kk], ii))
    near: list[list[str]] = [[] for _ in ids]
    for i, k in zip(ii[order].tolist(), kk[order].tolist(), strict=True):
        names = near[i]
        cat = cats[k]
        if len(names) < most and cat not in names:
            names.append(cat)
    return {jid: f"{cats[i]} near {', '.join(sorted(near[i]))}" if near[i] else cats[i] for i, jid in enumerate(ids)}


def instance_description(state: MissionState, inst_id: int, radius: float = 2.0, most: int = 3) -> str:
    """``d_j`` of one instance (see :func:`instance_descriptions`)."""
    return instance_descriptions(state, radius, most)[inst_id]


def field_texts(state: MissionState, radius: float = 2.0, most: int = 3) -> list[str]:
    """Every text whose embedding Eq. 2 and the proposal score need, de-duplicated in order.

    Order: open tasks' instructions ``q_tau`` and targets ``c_tar`` (task order), node
    texts (node order), instance descriptions ``d_j`` (instance id order).
    """
    out: list[str] = []
    seen: set[str] = set()

    def add(t: str) -> None:
        if t and t not in seen:
            seen.add(t)
            out.append(t)

    for t in state.open_tasks:
        add(t.spec.text)
        add(t.spec.target)
    for n in state.topology.nodes:
        add(n.text)
    descriptions = instance_descriptions(state, radius, most)
    for jid in sorted(descriptions):
        add(descriptions[jid])
    return out


def compatibility(state: MissionState, task: TaskLike, cfg: FieldConfig) -> dict[int, float]:
    """``a^tau_j = max_{n : iota_j in I_n} lambda_n cos(e_tau, e_n) + lambda_o cos(e_tau, e_j)``.

    Keys are instance ids (every instance; see the module note for instances in no node).
    All zeros when the instruction embedding ``e_tau`` is unavailable.
    """
    e_tau = embedding(state, _spec(task).text)
    if e_tau is None:
        return {jid: 0.0 for jid in sorted(state.instances)}
    descriptions = instance_descriptions(state, cfg.context_radius_m, cfg.context_max)
    obj = {jid: cosine(e_tau, embedding(state, descriptions[jid])) for jid in sorted(state.instances)}
    best_node: dict[int, float] = {}
    for n in state.topology.nodes:
        cn = cosine(e_tau, embedding(state, n.text))
        for jid in n.visible:
            if jid in obj:
                best_node[jid] = max(best_node.get(jid, -math.inf), cn)
    return {jid: cfg.lambda_n * best_node.get(jid, 0.0) + cfg.lambda_o * obj[jid] for jid in obj}


def _heat(state: MissionState, a: dict[int, float], xy: np.ndarray, sigma: float) -> np.ndarray:
    """``max_j [a_j]_+ kappa_sigma(x, x_j)`` at points ``xy`` (K, 2), free-space mask not applied."""
    ids = [j for j in sorted(a) if a[j] > 0.0]
    if not ids or xy.shape[0] == 0:
        return np.zeros(xy.shape[0])
    centres = np.array([instance_xy(state, j) for j in ids])
    weights = np.array([a[j] for j in ids])
    d2 = ((xy[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2)
    return np.asarray((weights[None, :] * np.exp(-d2 / (2.0 * sigma**2))).max(axis=1))


def field_at(state: MissionState, task: TaskLike, points: np.ndarray, cfg: FieldConfig, a: dict[int, float] | None = None) -> np.ndarray:
    """``H^tau(x)`` (Eq. 2) at map-frame points (K, 2); 0 off known free cells.

    ``a`` may pass precomputed ``compatibility`` values.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    occ = state.occupancy
    if occ is None or pts.shape[0] == 0:
        return np.zeros(pts.shape[0])
    comp = compatibility(state, task, cfg) if a is None else a
    rows = np.floor((pts[:, 1] - occ.origin_y) / occ.resolution).astype(np.int64)
    cols = np.floor((pts[:, 0] - occ.origin_x) / occ.resolution).astype(np.int64)
    h, w = occ.shape
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    free = np.zeros(pts.shape[0], dtype=bool)
    free[inside] = occ.grid[rows[inside], cols[inside]] == FREE
    return np.where(free, _heat(state, comp, pts, cfg.sigma), 0.0)


def field_grid(state: MissionState, task: TaskLike, cfg: FieldConfig) -> np.ndarray:
    """``H^tau`` over the whole occupancy grid (float32, zero outside known free space)."""
    occ = state.occupancy
    if occ is None:
        return np.zeros((0, 0), dtype=np.float32)
    out = np.zeros(occ.shape, dtype=np.float32)
    rr, cc = np.nonzero(occ.grid == FREE)
    if rr.size == 0:
        return out
    xy = np.stack([occ.origin_x + (cc + 0.5) * occ.resolution, occ.origin_y + (rr + 0.5) * occ.resolution], axis=1)
    out[rr, cc] = _heat(state, compatibility(state, task, cfg), xy, cfg.sigma)
    return out


def proposal_scores(state: MissionState, task: TaskLike) -> dict[int, float]:
    """``s^tau_n = cos(E_txt(c_tar), e_n)`` per topology node (0 where unavailable)."""
    e_tar = embedding(state, _spec(task).target)
    return {n.id: cosine(e_tar, embedding(state, n.text)) for n in state.topology.nodes}
