"""Watch a mission while it runs: ``--view spawn|connect[=URL]|web`` of ``corelnav run`` and ``live``.

The stream is an output of the same events as the log, never an input: the runtime calls
:class:`LiveViewer` with every recorded event right after it is appended
(``run_mission(listeners=...)``). It collects them per tick in
:class:`corelnav.viz.timeline.SnapshotFolder` (the fold behind ``corelnav view``) and,
once per tick, logs the tick's snapshot with :class:`corelnav.viz.rerun_view.RerunWriter`,
the same code that writes an offline recording, so the live stream and ``corelnav view``
of the finished log show the same entities.

A tick is logged when the runtime reports it over (``run_mission(on_tick=...)``, after
its last decision, before the adapter executes its commands); ``on_tick`` passes the
runtime's state, the fold of exactly the events the listener saw, which the snapshot
adopts instead of folding the tick again with ``engine.reducers.reduce`` (folding is
most of a run's time). Without ``on_tick`` the folder folds the events itself, and a
tick is logged when the next tick's first event arrives. Frames are logged only when
new, the heavy layers every ``field_every`` ticks. A failure inside the viewer is
reported once on stderr and turns the viewer off: it never stops a run.

Every server this starts listens on 127.0.0.1 only:

* ``spawn``: a native Rerun viewer (``rerun --bind 127.0.0.1 --port 9876``, detached so
  it stays open after the run), or the one already listening there;
* ``connect[=URL]``: a viewer or ``rerun --serve-grpc`` proxy that is already running
  (``rerun+http://HOST:PORT/proxy``, or a bare port; default the SDK's
  ``rerun+http://127.0.0.1:9876/proxy``); it must be reachable before the run starts;
* ``web``: ``rerun --serve-web --bind 127.0.0.1`` as a child process (a gRPC proxy that
  buffers the stream, and the web viewer); its URL is printed on stderr. After the
  run it keeps serving until Ctrl-C when stdin is a terminal, then it is stopped.

``rerun`` (the viz extra) and the engine are imported only when a viewer is opened.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib.util import find_spec
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import quote, urlsplit

import click

from corelnav.errors import UserError
from corelnav.viz.view_option import (  # re-exported: the option's part, light enough for the CLI's start-up
    DEFAULT_PORT,
    DEFAULT_URL,
    LOOPBACK,
    VIEW_HELP,
    ViewTarget,
    grpc_url,
    parse_view,
    view_option,
)

if TYPE_CHECKING:  # this module is imported by ``corelnav --help``: nothing heavy at import time
    from engine.events.base import Event
    from engine.events.types import MissionStarted
    from engine.reducers.state import MissionState

#: bounded waits: a server to come up, a reachable viewer to accept, the last data to leave
START_TIMEOUT_S = 20.0
CONNECT_TIMEOUT_S = 3.0
FLUSH_TIMEOUT_S = 15.0

class ViewError(UserError):
    """Exit 2 with one line, like every bad input of the CLI (a viewer that cannot be reached is input)."""


# ----------------------------------------------------------------------------- the listener


class LiveViewer:
    """Runtime listener: collect each recorded event, log each finished tick to a ``RecordingStream``.

    Pass it as ``listeners=[viewer]`` and ``on_tick=viewer.on_tick`` to ``run_mission``;
    ``close()`` at the end. ``on_error`` receives the one warning if it stops (stderr).
    """

    def __init__(self, rec: Any, field_every: int = 10, on_error: Callable[[str], None] | None = None) -> None:
        from corelnav.viz.timeline import SnapshotFolder
        from engine.events.types import MissionEnded, MissionStarted, TasksRegistered

        self._types = (MissionStarted, TasksRegistered, MissionEnded)
        self.rec = rec
        self.field_every = field_every
        self.folder = SnapshotFolder()
        self.writer: Any = None
        self.robots: list[str] = []
        self.tasks: list[str] = []
        self.disabled = False
        self.closed = False
        self.on_error = on_error or (lambda msg: click.echo(msg, err=True))

    # the two hooks of ``run_mission``
    def __call__(self, e: Event) -> None:
        self._guard(self._feed, e)

    def on_tick(self, state: MissionState) -> None:
        """The runtime's ``on_tick``: the tick is over and ``state`` is the fold of every event so far.

        The snapshot adopts that state rather than folding the tick's events again (the
        fold is what a run spends most of its time on).
        """
        self._guard(self._emit, state)

    def close(self, timeout: float = FLUSH_TIMEOUT_S, quiet: bool = False) -> None:
        """Log what is pending and push it out (within ``timeout`` s); the stream is disconnected. Idempotent.

        A viewer that is gone by now is a warning (none when ``quiet``), never an error.
        """
        if self.closed:
            return
        self.closed = True
        self._guard(self._emit)
        try:
            self.rec.flush(timeout_sec=timeout)
        except Exception as exc:  # the viewer went away (closed, or the same Ctrl-C): the run is done anyway
            if not (self.disabled or quiet):
                self.on_error(f"corelnav: warning: the live viewer did not take the last data ({type(exc).__name__}: {exc})")
        finally:
            try:
                self.rec.disconnect()
            except Exception:
                pass

    @property
    def entities(self) -> set[str]:
        return set(self.writer.stats.entities) if self.writer is not None else set()

    # ------------------------------------------------------------------ internals

    def _guard(self, fn: Callable[..., None], *args: Any) -> None:
        if self.disabled:
            return
        try:
            fn(*args)
        except Exception as exc:  # an output must not stop a mission
            self.disabled = True
            self.on_error(f"corelnav: warning: live viewer stopped ({type(exc).__name__}: {exc}); the run and its log go on")

    def _feed(self, e: Event) -> None:
        started, registered, ended = self._types
        if isinstance(e, started) and self.writer is None:
            self._start(e)
        snap = self.folder.feed(e)
        if snap is not None:
            self._log(snap)
        if isinstance(e, registered):
            new = [t.id for t in e.tasks if t.id not in self.tasks]
            if new:  # tasks parsed from the instruction at tick 0: give their fields a panel
                self.tasks.extend(new)
                self._send_blueprint()
        if isinstance(e, ended):
            self._emit()

    def _start(self, start: MissionStarted) -> None:
        from corelnav.viz.rerun_view import RerunWriter, mission_robots, mission_tasks

        self.robots = mission_robots(start)
        self.tasks = mission_tasks(start)
        self.writer = RerunWriter(self.rec, start, self.field_every)
        self._send_blueprint()
        self.writer.header()

    def _send_blueprint(self) -> None:
        from corelnav.viz.rerun_view import blueprint

        self.rec.send_blueprint(blueprint(self.robots, self.tasks), make_active=True, make_default=True)

    def _emit(self, state: MissionState | None = None) -> None:
        snap = self.folder.flush(state)
        if snap is not None:
            self._log(snap)

    def _log(self, snap: Any) -> None:
        if self.writer is None:  # events before MissionStarted: a log always starts with it
            from corelnav.viz.rerun_view import RerunWriter

            self.writer = RerunWriter(self.rec, None, self.field_every)
            self.writer.header()
        self.writer.snapshot(snap)


# ----------------------------------------------------------------------------- servers and sinks


def rerun_executable() -> str:
    """The ``rerun`` binary of the installed rerun-sdk (``RERUN_CLI_PATH`` overrides, as for its wrapper)."""
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    spec = find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        exe = Path(spec.origin).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if exe.exists():
            return str(exe)
    found = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    if not Path(found).exists():
        raise ViewError("--view: the rerun executable was not found (it comes with rerun-sdk)")
    return found


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def reachable(host: str, port: int, timeout: float = CONNECT_TIMEOUT_S) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _url_host_port(url: str) -> tuple[str, int]:
    parts = urlsplit(url)
    return parts.hostname or LOOPBACK, parts.port or (DEFAULT_PORT if parts.scheme == "rerun+http" else 443)


def start_server(args: Sequence[str], port: int, detach: bool = False) -> subprocess.Popen[bytes]:
    """Start ``rerun ARGS``; wait, bounded, until ``port`` accepts.

    ``detach``: in a session of its own, so that it outlives us (a viewer window);
    otherwise it stays in our process group and a Ctrl-C in the terminal reaches it too.
    """
    env = {**os.environ, "RERUN_APP_ONLY": "true"}  # a child of ours: no first-run analytics banner
    proc = subprocess.Popen([rerun_executable(), *args], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env, start_new_session=detach)
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ViewError(f"--view: `rerun {' '.join(args)}` exited with status {proc.returncode}")
        if reachable(LOOPBACK, port, timeout=0.5):
            return proc
        time.sleep(0.1)
    stop_process(proc)
    raise ViewError(f"--view: `rerun {' '.join(args)}` did not listen on {LOOPBACK}:{port} within {START_TIMEOUT_S:.0f} s")


def stop_process(proc: subprocess.Popen[bytes], timeout: float = 5.0) -> None:
    """Stop a server we started, bounded: terminate, then kill.

    A child that leads a process group of its own (started detached; the ``rerun``
    wrapper script and its binary) is stopped as a group, any other by its pid alone.
    """
    for force in (False, True):
        if proc.poll() is not None:
            return
        try:
            if hasattr(os, "killpg") and os.getpgid(proc.pid) == proc.pid:
                os.killpg(proc.pid, signal.SIGKILL if force else signal.SIGTERM)
            elif force:
                proc.kill()
            else:
                proc.terminate()
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout)
            return
        except subprocess.TimeoutExpired:
            continue


def web_url(web_port: int, grpc_port: int) -> str:
    return f"http://{LOOPBACK}:{web_port}/?url={quote(f'rerun+http://{LOOPBACK}:{grpc_port}/proxy', safe='')}"


def spawn_viewer() -> str:
    """A native viewer on 127.0.0.1:9876 (the one already there, else a new detached one); its URL."""
    from corelnav.viz.commands import has_display

    if not reachable(LOOPBACK, DEFAULT_PORT, timeout=0.5):
        if not has_display():
            raise ViewError("--view spawn: no display to open a viewer on (use --view web, or connect=URL to a viewer elsewhere)")
        start_server(["--bind", LOOPBACK, "--port", str(DEFAULT_PORT), "--expect-data-soon"], DEFAULT_PORT, detach=True)
    return DEFAULT_URL


@dataclass
class LiveSession:
    """An open live view: the listener, and the server process it started (``web``)."""

    viewer: LiveViewer
    target: ViewTarget
    url: str
    web: str | None = None
    server: subprocess.Popen[bytes] | None = None
    listeners: tuple[Callable[[Event], None], ...] = field(default=())

    @property
    def on_tick(self) -> Callable[[MissionState], None]:
        return self.viewer.on_tick

    def close(self, wait: bool = False, timeout: float = FLUSH_TIMEOUT_S, quiet: bool = False) -> None:
        try:
            self.viewer.close(timeout, quiet)
            if self.server is not None and wait and self.server.poll() is None:
                click.echo(f"corelnav: the web viewer keeps serving at {self.web}; press Ctrl-C to stop it", err=True)
                try:
                    self.server.wait()
                except KeyboardInterrupt:
                    pass
        finally:
            if self.server is not None:
                stop_process(self.server)


def open_view(target: ViewTarget, field_every: int = 10, application_id: str = "corelnav") -> LiveSession:
    """Start or reach the viewer of ``target`` and return the session whose listener feeds it."""
    from corelnav.extras import require

    require("viz", why="--view")
    import rerun as rr

    server: subprocess.Popen[bytes] | None = None
    web: str | None = None
    if target.mode == "spawn":
        url = spawn_viewer()
    elif target.mode == "connect":
        url = target.url or DEFAULT_URL
        host, port = _url_host_port(url)
        if not reachable(host, port):
            raise ViewError(f"--view connect: no Rerun viewer or proxy is listening at {url} (start one with `rerun`, or use --view spawn|web)")
    else:
        gport, wport = free_port(), free_port()
        server = start_server(["--serve-web", "--bind", LOOPBACK, "--port", str(gport), "--web-viewer-port", str(wport)], gport)
        url = f"rerun+http://{LOOPBACK}:{gport}/proxy"
        web = web_url(wport, gport)
        click.echo(f"corelnav: Rerun web viewer: {web}", err=True)
    rec = rr.RecordingStream(application_id)
    rec.connect_grpc(url)
    viewer = LiveViewer(rec, field_every)
    return LiveSession(viewer, target, url, web, server, (viewer,))


@dataclass(frozen=True)
class NoView:
    """What ``watch(None)`` yields: no listener, no tick hook."""

    listeners: tuple[Callable[[Event], None], ...] = ()
    on_tick: Callable[[MissionState], None] | None = None


@contextmanager
def watch(target: ViewTarget | None, field_every: int = 10) -> Iterator[LiveSession | NoView]:
    """``with watch(view) as v: run_mission(..., listeners=v.listeners, on_tick=v.on_tick)``.

    Opens the viewer first (bad input exits 2 before anything runs) and closes it however
    the run ends; ``web`` keeps serving after a finished run until Ctrl-C when stdin is a
    terminal (after the command has printed its result).
    """
    if target is None:
        yield NoView()
        return
    session = open_view(target, field_every)
    finished = False
    try:
        yield session
        finished = True
    finally:
        linger = finished and session.server is not None and sys.stdin is not None and sys.stdin.isatty()
        ctx = click.get_current_context(silent=True)
        if linger and ctx is not None:
            # the stream is complete now; the server waits for Ctrl-C only once the command
            # has printed its result (click runs close callbacks when the command is done)
            session.viewer.close()
            ctx.call_on_close(lambda: session.close(wait=True))
        else:  # an interrupted run: the server may be gone (the same Ctrl-C), do not wait long on it
            session.close(wait=linger, timeout=FLUSH_TIMEOUT_S if finished else 2.0, quiet=not finished)


__all__ = [
    "DEFAULT_URL",
    "VIEW_HELP",
    "LiveSession",
    "LiveViewer",
    "NoView",
    "ViewError",
    "ViewTarget",
    "grpc_url",
    "open_view",
    "parse_view",
    "view_option",
    "watch",
]
