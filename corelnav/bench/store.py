"""The results store: SQLAlchemy models for runs, methods, episodes and subtasks.

SQLite by default (``runs/results.db``); any SQLAlchemy URL with ``--db`` (PostgreSQL
for a store shared by a cluster). An episode is identified by its suite, index, seed,
mission hash and method-config hash: a resumed bench skips what is already stored,
and each episode's rows are written in one transaction, so an interrupted bench leaves
no partial rows.
"""

from __future__ import annotations

import hashlib
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    UniqueConstraint,
    create_engine,
    select,
)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, relationship

DEFAULT_DB = "sqlite:///runs/results.db"


class Base(DeclarativeBase):
    pass


class BenchRun(Base):
    """One ``corelnav bench`` invocation (several may fill one store)."""

    __tablename__ = "bench_runs"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    created: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    suite: Mapped[str] = mapped_column(String(64))
    methods: Mapped[str] = mapped_column(Text)
    episodes: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(Integer)
    executor: Mapped[str] = mapped_column(String(32))
    command: Mapped[str] = mapped_column(Text, default="")


class MethodConfig(Base):
    """A policy preset with its full config; identical configs share a row."""

    __tablename__ = "method_configs"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64))
    config_hash: Mapped[str] = mapped_column(String(64), unique=True)
    config: Mapped[dict[str, Any]] = mapped_column(JSON)


class EpisodeRow(Base):
    __tablename__ = "episodes"
    __table_args__ = (UniqueConstraint("suite", "episode_index", "seed", "n_robots", "mission_hash", "method_id", name="uq_episode"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("bench_runs.id"))
    method_id: Mapped[int] = mapped_column(ForeignKey("method_configs.id"))
    method: Mapped[str] = mapped_column(String(64))
    suite: Mapped[str] = mapped_column(String(64))
    episode_index: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(Integer)
    n_robots: Mapped[int] = mapped_column(Integer)
    mission_name: Mapped[str] = mapped_column(String(128))
    mission_hash: Mapped[str] = mapped_column(String(64))
    status: Mapped[str] = mapped_column(String(16))  # ok | failed
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    digest: Mapped[str | None] = mapped_column(String(64), nullable=True)
    log_path: Mapped[str | None] = mapped_column(Text, nullable=True)
    ticks: Mapped[int] = mapped_column(Integer, default=0)
    success: Mapped[bool] = mapped_column(Boolean, default=False)
    spl: Mapped[float] = mapped_column(Float, default=0.0)
    L: Mapped[float] = mapped_column(Float, default=0.0)
    P: Mapped[float] = mapped_column(Float, default=0.0)
    tokens: Mapped[int] = mapped_column(Integer, default=0)
    region: Mapped[str | None] = mapped_column(String(16), nullable=True)
    wall_s: Mapped[float] = mapped_column(Float, default=0.0)
    subtasks: Mapped[list[SubtaskRow]] = relationship(back_populates="episode", cascade="all, delete-orphan")


class SubtaskRow(Base):
    __tablename__ = "subtasks"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[int] = mapped_column(ForeignKey("episodes.id"))
    task: Mapped[str] = mapped_column(String(32))
    relational: Mapped[bool] = mapped_column(Boolean)
    support_kind: Mapped[str] = mapped_column(String(16))
    success: Mapped[bool] = mapped_column(Boolean)
    closed_by: Mapped[str | None] = mapped_column(String(64), nullable=True)
    tick: Mapped[int | None] = mapped_column(Integer, nullable=True)
    instance: Mapped[int | None] = mapped_column(Integer, nullable=True)
    episode: Mapped[EpisodeRow] = relationship(back_populates="subtasks")


def config_hash(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()


def open_store(url: str | None) -> Engine:
    url = url or DEFAULT_DB
    if url.startswith("sqlite:///") and not url.startswith("sqlite:///:memory:"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(url, future=True)
    Base.metadata.create_all(engine)
    return engine


def new_run(engine: Engine, suite: str, methods: list[str], episodes: int, seed: int, executor: str, command: str) -> int:
    with Session(engine) as s, s.begin():
        run = BenchRun(created=datetime.now(UTC), suite=suite, methods=",".join(methods), episodes=episodes, seed=seed, executor=executor, command=command)
        s.add(run)
        s.flush()
        return int(run.id)


def method_id(engine: Engine, name: str, config: dict[str, Any]) -> int:
    h = config_hash(config)
    with Session(engine) as s, s.begin():
        row = s.scalar(select(MethodConfig).where(MethodConfig.config_hash == h))
        if row is None:
            row = MethodConfig(name=name, config_hash=h, config=config)
            s.add(row)
            s.flush()
        return int(row.id)


def done_keys(engine: Engine, suite: str) -> set[tuple[int, int, int, str, int]]:
    """(index, seed, n_robots, mission_hash, method_id) of episodes already stored."""
    with Session(engine) as s:
        rows = s.execute(
            select(EpisodeRow.episode_index, EpisodeRow.seed, EpisodeRow.n_robots, EpisodeRow.mission_hash, EpisodeRow.method_id).where(EpisodeRow.suite == suite)
        ).all()
    return {(int(a), int(b), int(c), str(d), int(e)) for a, b, c, d, e in rows}


def store_episode(engine: Engine, run_id: int, mid: int, result: dict[str, Any]) -> None:
    """Write one episode and its subtasks atomically (one transaction)."""
    score = result.get("score") or {}
    with Session(engine) as s, s.begin():
        ep = EpisodeRow(
            run_id=run_id,
            method_id=mid,
            method=result["method"],
            suite=result["suite"],
            episode_index=result["index"],
            seed=result["seed"],
            n_robots=result["n_robots"],
            mission_name=result["mission_name"],
            mission_hash=result["mission_hash"],
            status=result["status"],
            error=result.get("error"),
            digest=result.get("digest"),
            log_path=result.get("log_path"),
            ticks=int(result.get("ticks", 0)),
            success=bool(score.get("success", False)),
            spl=float(score.get("spl", 0.0)),
            L=float(score.get("L", 0.0)),
            P=float(score.get("P", 0.0)),
            tokens=int(score.get("tokens", 0)),
            region=score.get("region"),
            wall_s=float(result.get("wall_s", 0.0)),
        )
        for tid, t in sorted((score.get("tasks") or {}).items()):
            ep.subtasks.append(
                SubtaskRow(
                    task=tid,
                    relational=bool(t.get("relational", False)),
                    support_kind=str(t.get("support_kind", "none")),
                    success=bool(t.get("success", False)),
                    closed_by=t.get("closed_by"),
                    tick=t.get("tick"),
                    instance=t.get("instance"),
                )
            )
        s.add(ep)


def load_episodes(engine: Engine, suite: str | None = None) -> list[dict[str, Any]]:
    """Every stored episode with its subtasks, as plain dicts (what tables read)."""
    with Session(engine) as s:
        q = select(EpisodeRow)
        if suite is not None:
            q = q.where(EpisodeRow.suite == suite)
        out = []
        for ep in s.scalars(q.order_by(EpisodeRow.id)):
            out.append(
                {
                    "method": ep.method,
                    "suite": ep.suite,
                    "index": ep.episode_index,
                    "seed": ep.seed,
                    "n_robots": ep.n_robots,
                    "mission_name": ep.mission_name,
                    "mission_hash": ep.mission_hash,
                    "status": ep.status,
                    "error": ep.error,
                    "digest": ep.digest,
                    "log_path": ep.log_path,
                    "ticks": ep.ticks,
                    "success": ep.success,
                    "spl": ep.spl,
                    "L": ep.L,
                    "P": ep.P,
                    "tokens": ep.tokens,
                    "region": ep.region,
                    "wall_s": ep.wall_s,
                    "subtasks": [
                        {"task": st.task, "relational": st.relational, "support_kind": st.support_kind, "success": st.success, "closed_by": st.closed_by, "tick": st.tick}
                        for st in ep.subtasks
                    ],
                }
            )
    return out
