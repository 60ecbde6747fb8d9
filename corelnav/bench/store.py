"""The results store: SQLAlchemy models for runs, methods, episodes and subtasks.

SQLite by default (``runs/results.db``); any SQLAlchemy URL with ``--db`` (PostgreSQL
for a store shared by a cluster). An episode is identified by its suite, index, seed,
team size, mission hash, method config (name and config hash), the tick budget it ran
under and the code version that ran it (:func:`corelnav.bench.runner.code_version`): a
resumed bench skips exactly what is already stored, and a change of ``--ticks``, of a
``--set`` or of the code runs the episodes again. Each episode's rows are written in one
transaction, so an interrupted bench leaves no partial rows.

Layout: the ``store_meta`` table records :data:`SCHEMA_VERSION`. A store of another
layout is refused (:class:`StoreError`, exit 2 telling the user to use a new ``--db``),
never migrated: the episodes of the first layout carry no tick budget and no code
version, so nothing could say which code they belong to, and serving them as if they
were this code's is what the key exists to prevent.

A ``--db`` that cannot be parsed, whose driver is missing or whose server cannot be
reached is a :class:`StoreError` too (the URL shown with its password masked), raised
before anything is written.
"""

from __future__ import annotations

import hashlib
import json
import re
import shlex
from collections.abc import Sequence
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
    inspect,
    select,
)
from sqlalchemy.engine import URL, Engine, make_url
from sqlalchemy.exc import ArgumentError, IntegrityError, NoSuchModuleError, SQLAlchemyError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, relationship

DEFAULT_DB = "sqlite:///runs/results.db"
#: the layout of the tables below; a store of another layout is refused (see the module docstring)
SCHEMA_VERSION = 2
#: seconds to wait for a database server before giving up (unless the URL sets connect_timeout)
CONNECT_TIMEOUT_S = 10


class StoreError(Exception):
    """``--db`` is malformed, unreachable or of another layout (bad input: exit 2)."""


class Base(DeclarativeBase):
    pass


class StoreMeta(Base):
    """Key/value facts about the store itself (``schema``: :data:`SCHEMA_VERSION`)."""

    __tablename__ = "store_meta"
    key: Mapped[str] = mapped_column(String(32), primary_key=True)
    value: Mapped[str] = mapped_column(Text)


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
    """A policy preset with its full config; one row per (preset name, config).

    The name is part of the identity: two presets whose configs coincide (``greedy`` and
    ``corelnav --set exploration.strategy=greedy``) are still two methods.
    """

    __tablename__ = "method_configs"
    __table_args__ = (UniqueConstraint("name", "config_hash", name="uq_method_config"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64))
    config_hash: Mapped[str] = mapped_column(String(64))
    config: Mapped[dict[str, Any]] = mapped_column(JSON)


class EpisodeRow(Base):
    __tablename__ = "episodes"
    #: the episode key (see the module docstring): one row per key, whatever its status
    __table_args__ = (UniqueConstraint("suite", "episode_index", "seed", "n_robots", "mission_hash", "method_id", "budget_ticks", "code_version",
                                       name="uq_episode"),)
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
    budget_ticks: Mapped[int] = mapped_column(Integer)  # the tick budget the episode ran under
    code_version: Mapped[str] = mapped_column(String(64))  # runner.code_version() of the code that ran it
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
    #: verification and association quality counts (``runner.quality_of``): {"verification", "association"}
    quality: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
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


def _mask(text: str) -> str:
    """``text`` with any URL password masked: :func:`mask_command`, and ``//user:password@`` even without a scheme."""
    return mask_command(re.sub(r"(//[^:/@\s]*:)[^@/\s]*@", r"\1***@", text))


def display_url(url: str | URL) -> str:
    """The URL as it may be printed: its password, if any, masked (in the query too)."""
    try:
        u = url if isinstance(url, URL) else make_url(url)
    except (ArgumentError, ValueError):
        return _mask(str(url))
    return _mask(u.render_as_string(hide_password=True))


#: ``scheme://[user]:password@`` in a free argument; the password runs to its *last* ``@``
_ARG_PASSWORD = re.compile(r"(?is)\b([a-z][a-z0-9+.-]*://[^/\s:@]*:).*@")
#: ``?password=...`` (libpq reads a password from the query too)
_QUERY_PASSWORD = re.compile(r"(?i)([?&](?:password|passwd|pwd)=)[^&\s'\"]*")


def mask_command(command: str | Sequence[str]) -> str:
    """The command line as it may be stored: every argument with any URL password masked.

    ``postgresql://user:secret@host/db`` (alone, as ``--db=...`` or inside any argument)
    becomes ``postgresql://user:***@host/db``. An argv list is masked argument by argument
    (a password with a space in it stays one argument) and joined with :func:`shlex.join`;
    a string is masked word by word. Masking is idempotent.
    """
    def one(arg: str) -> str:
        # everything between ``user:`` and the last ``@`` covers what SQLAlchemy reads as the password
        return _QUERY_PASSWORD.sub(r"\1***", _ARG_PASSWORD.sub(lambda m: m.group(1) + "***@", arg))

    if isinstance(command, str):
        return " ".join(one(a) for a in command.split(" "))
    return shlex.join(one(str(a)) for a in command)


def parse_url(url: str | None) -> URL:
    """``--db`` as a URL of a known database kind (no connection yet), else :class:`StoreError`."""
    text = DEFAULT_DB if url is None else url
    try:
        u = make_url(text)
    except (ArgumentError, ValueError):
        raise StoreError(f"--db '{_mask(text)}': not a database URL; expected an SQLAlchemy URL such as {DEFAULT_DB} "
                         "or postgresql+psycopg://USER@HOST/DBNAME") from None
    try:
        u.get_dialect()
    except NoSuchModuleError:
        raise StoreError(f"--db {display_url(u)}: unknown database kind '{u.drivername}'; expected sqlite:///PATH "
                         "or postgresql+psycopg://USER@HOST/DBNAME") from None
    return u


def sqlite_path(u: URL) -> Path | None:
    """The file of a SQLite URL (None for another database or an in-memory one)."""
    if u.get_backend_name() != "sqlite" or not u.database or u.database == ":memory:" or u.database.startswith("file:"):
        return None
    return Path(u.database)


def _reason(e: BaseException, u: URL) -> str:
    """The first line of the driver's message, with the URL's password masked in it."""
    cause = getattr(e, "orig", None) or e
    text = str(cause).strip()
    line = text.splitlines()[0] if text else type(cause).__name__
    secrets = [u.password] + [v for k, v in u.query.items() if k.lower() in ("password", "passwd", "pwd")]
    for secret in secrets:
        for one in (secret,) if isinstance(secret, str) or secret is None else secret:
            if one:
                line = line.replace(str(one), "***")
    return _mask(line)


def _check_layout(engine: Engine, shown: str, create: bool) -> None:
    with engine.connect() as c:
        tables = set(inspect(c).get_table_names())
        schema = c.execute(select(StoreMeta.value).where(StoreMeta.key == "schema")).scalar() if "store_meta" in tables else None
    if not tables & set(Base.metadata.tables):
        if not create:
            raise StoreError(f"--db {shown}: not a results store (it has none of its tables); run corelnav bench with this --db first")
        return
    if schema == str(SCHEMA_VERSION):
        return
    if schema is not None and schema.isdigit() and int(schema) > SCHEMA_VERSION:
        raise StoreError(f"--db {shown}: a results store of a newer corelnav (layout {schema}, this one reads {SCHEMA_VERSION}); "
                         "upgrade corelnav or use a new --db")
    raise StoreError(f"--db {shown}: a results store of an older corelnav (layout {schema or 1}, this one is {SCHEMA_VERSION}): its episodes "
                     "record no tick budget or code version, so none can be matched to this code; use a new --db (or move this store aside)")


def _stamp(engine: Engine) -> None:
    with Session(engine) as s:
        if s.get(StoreMeta, "schema") is not None:
            return
        s.add(StoreMeta(key="schema", value=str(SCHEMA_VERSION)))
        try:
            s.commit()
        except IntegrityError:  # another bench stamped it first
            s.rollback()


def open_store(url: str | None, create: bool = True) -> Engine:
    """Connect to the results store, check its layout and (``create``) make its tables.

    ``create=False`` (``report``) writes nothing: a store that does not exist yet is a
    :class:`StoreError`. Every failure to parse, reach or read ``url`` is one.
    """
    u = parse_url(url)
    shown = display_url(u)
    path = sqlite_path(u)
    if path is not None and not create and not path.is_file():
        raise StoreError(f"--db {shown}: no results store there (no file {path}); run corelnav bench with this --db first")
    if path is not None and create:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise StoreError(f"--db {shown}: cannot create the directory {path.parent} ({e.strerror or e})") from None
    kwargs: dict[str, Any] = {}
    if u.get_backend_name() == "postgresql" and "connect_timeout" not in u.query:
        kwargs["connect_args"] = {"connect_timeout": CONNECT_TIMEOUT_S}
    try:
        engine = create_engine(u, **kwargs)
    except ImportError as e:
        raise StoreError(f"--db {shown}: the database driver of '{u.drivername}' is not installed ({e})") from None
    try:
        _check_layout(engine, shown, create)
        if create:
            Base.metadata.create_all(engine)
            _stamp(engine)
    except StoreError:
        engine.dispose()
        raise
    except SQLAlchemyError as e:
        engine.dispose()
        raise StoreError(f"--db {shown}: cannot open the results store ({_reason(e, u)})") from None
    return engine


def new_run(engine: Engine, suite: str, methods: list[str], episodes: int, seed: int, executor: str, command: str | Sequence[str]) -> int:
    """A bench run's row; ``command`` (argv or a string) is stored with URL passwords masked (:func:`mask_command`)."""
    with Session(engine) as s, s.begin():
        run = BenchRun(created=datetime.now(UTC), suite=suite, methods=",".join(methods), episodes=episodes, seed=seed, executor=executor,
                       command=mask_command(command))
        s.add(run)
        s.flush()
        return int(run.id)


def method_id(engine: Engine, name: str, config: dict[str, Any]) -> int:
    """The id of the (name, config) row, made on first use (another bench may race to make it)."""
    h = config_hash(config)
    q = select(MethodConfig.id).where(MethodConfig.name == name, MethodConfig.config_hash == h)
    for _ in range(2):
        with Session(engine) as s:
            found = s.scalar(q)
            if found is not None:
                return int(found)
            row = MethodConfig(name=name, config_hash=h, config=config)
            s.add(row)
            try:
                s.commit()
                return int(row.id)
            except IntegrityError:
                s.rollback()
    raise RuntimeError(f"could not store the config of method {name}")  # pragma: no cover


#: (index, seed, n_robots, mission_hash, method_id, budget_ticks, code_version): an episode within a suite
EpisodeKey = tuple[int, int, int, str, int, int, str]


def done_keys(engine: Engine, suite: str) -> dict[EpisodeKey, str]:
    """The key of every episode of ``suite`` already stored, with its status (ok | failed)."""
    with Session(engine) as s:
        rows = s.execute(
            select(EpisodeRow.episode_index, EpisodeRow.seed, EpisodeRow.n_robots, EpisodeRow.mission_hash, EpisodeRow.method_id,
                   EpisodeRow.budget_ticks, EpisodeRow.code_version, EpisodeRow.status).where(EpisodeRow.suite == suite)
        ).all()
    return {(int(a), int(b), int(c), str(d), int(e), int(f), str(g)): str(st) for a, b, c, d, e, f, g, st in rows}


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
            budget_ticks=int(result["budget_ticks"]),
            code_version=str(result["code_version"]),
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
            quality={"verification": result.get("verification"), "association": result.get("association"), "parse": result.get("parse")},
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
    """Every stored episode with its subtasks and its key, as plain dicts (what tables read)."""
    with Session(engine) as s:
        q = select(EpisodeRow, MethodConfig.config_hash).join(MethodConfig, EpisodeRow.method_id == MethodConfig.id)
        if suite is not None:
            q = q.where(EpisodeRow.suite == suite)
        out = []
        for ep, chash in s.execute(q.order_by(EpisodeRow.id)):
            out.append(
                {
                    "method": ep.method,
                    "method_id": ep.method_id,
                    "config_hash": chash,
                    "suite": ep.suite,
                    "index": ep.episode_index,
                    "seed": ep.seed,
                    "n_robots": ep.n_robots,
                    "mission_name": ep.mission_name,
                    "mission_hash": ep.mission_hash,
                    "budget_ticks": ep.budget_ticks,
                    "code_version": ep.code_version,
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
                    "verification": (ep.quality or {}).get("verification"),
                    "association": (ep.quality or {}).get("association"),
                    "parse": (ep.quality or {}).get("parse"),
                    "subtasks": [
                        {"task": st.task, "relational": st.relational, "support_kind": st.support_kind, "success": st.success, "closed_by": st.closed_by, "tick": st.tick}
                        for st in ep.subtasks
                    ],
                }
            )
    return out


def load_configs(engine: Engine) -> dict[str, dict[str, Any]]:
    """config_hash -> the full policy config, for every config stored."""
    with Session(engine) as s:
        return {str(h): dict(c) for h, c in s.execute(select(MethodConfig.config_hash, MethodConfig.config))}


def episode_key(ep: dict[str, Any]) -> EpisodeKey:
    """The key of a loaded episode (:func:`load_episodes`), as :func:`done_keys` has it."""
    return (int(ep["index"]), int(ep["seed"]), int(ep["n_robots"]), str(ep["mission_hash"]), int(ep["method_id"]),
            int(ep["budget_ticks"]), str(ep["code_version"]))
