"""A resident corelnav for what-if forks: ``corelnav serve``, and ``whatif`` (and ``inspect``) handed to it.

Why: a fresh ``corelnav whatif`` spends 0.8-0.9 s importing numpy, scipy, pydantic,
OpenCV and the MCAP reader and building the event models before its first decision
(issue 12 asks for <= 1 s at any tick); a process that has all of that loaded forks in
0.2-0.5 s. ``corelnav serve`` is that process: it listens on a Unix socket and runs the
``whatif`` commands handed to it, one at a time, as the command would have run in the
client's own process — the same arguments, working directory and environment — and
sends back what it printed and its exit code. Scrubbing a timeline ("what if robot 1 had
gone left at tick 40, or 41?") is a series of such forks.

- ``inspect`` of a log its summary cache does not hold (``corelnav.summary_cache``) is handed
  over too, so that its process imports none of what the summary needs (numpy,
  pydantic, OpenCV, mcap); the server stores the summary, the next inspect finds it.
- Hand-over: ``whatif`` looks for the socket (``$CORELNAV_SERVE_SOCKET``, else
  ``serve.sock`` in the user's cache directory) before it imports anything heavy. Where
  nothing listens there, where the server runs other code (its source fingerprint,
  ``corelnav.fingerprint``, differs from the client's: an edit, an upgrade) or where
  ``CORELNAV_NO_SERVE`` is set, the command forks in its own process as ever. A fork in
  the server is the same computation on the same inputs: same log, same digest
  (``tests/whatif/test_resident.py``); ``whatif --json`` says where it ran
  (``timing.resident``).
- Trust: the socket is created with mode 0600 and each side checks that the other
  runs as the same user (``SO_PEERCRED``); the client's environment (model keys
  included) travels only over that socket.
- Interrupts: Ctrl-C in the client asks the server to stop that fork (``SIGUSR1``): it
  ends as an interrupted run does, its log closed, exit 130. Ctrl-C (or SIGTERM) in the
  server stops a fork in progress the same way, or the server when it is idle.
- Idle: the server exits after ``--idle-timeout`` seconds without a request.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import struct
import sys
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from engine import usercache

if TYPE_CHECKING:
    import socket

SOCKET_ENV = "CORELNAV_SERVE_SOCKET"
NO_SERVE_ENV = "CORELNAV_NO_SERVE"
#: the commands a server runs (the others always run where they are typed): forks, and
#: summaries of logs not yet in the summary cache
SERVED = ("whatif", "inspect")
#: True in the server's process: a command it runs is never handed over again
SERVING = False
_ACTIVE = False
_PEERCRED = struct.Struct("3i")  # pid, uid, gid


class ServeError(Exception):
    """The server cannot start (a server already answers on the socket, a path too long ...)."""


def socket_path() -> Path:
    env = os.environ.get(SOCKET_ENV)
    return Path(env) if env else usercache.cache_home() / "serve.sock"


def _peer(conn: socket.socket) -> tuple[int, int]:
    """The other end's pid and uid (Linux ``SO_PEERCRED``)."""
    import socket

    pid, uid, _gid = _PEERCRED.unpack(conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _PEERCRED.size))
    return pid, uid


def _send(conn: socket.socket, obj: dict[str, Any]) -> None:
    conn.sendall(json.dumps(obj).encode() + b"\n")


def _receive(stream: io.BufferedReader) -> dict[str, Any] | None:
    line = stream.readline()
    if not line:
        return None
    obj = json.loads(line)
    return obj if isinstance(obj, dict) else None


# --------------------------------------------------------------------------- client


def hand_over(argv: list[str]) -> int | None:
    """Run ``corelnav ARGV`` in a server of this user that runs this code; its exit code, or
    None where there is none (then the caller runs the command itself)."""
    if SERVING or os.environ.get(NO_SERVE_ENV):
        return None
    path = socket_path()
    if not path.exists():  # no server: the common case pays no socket import
        return None
    import socket

    if not hasattr(socket, "SO_PEERCRED"):
        return None
    from corelnav.fingerprint import source_fingerprint

    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        try:
            conn.connect(str(path))
            server_pid, uid = _peer(conn)
        except OSError:  # a socket file left by a server that is gone
            return None
        if uid != os.getuid():
            return None
        _send(conn, {"argv": argv, "cwd": os.getcwd(), "env": dict(os.environ), "fingerprint": source_fingerprint()})
        stream = conn.makefile("rb")
        reply = _waiting(stream, server_pid)
        if reply is None or "refused" in reply:
            if reply is not None:
                print(f"corelnav: the server on {path} {reply['refused']}; forking here", file=sys.stderr)
            return None
        sys.stdout.write(str(reply.get("stdout", "")))
        sys.stdout.flush()
        sys.stderr.write(str(reply.get("stderr", "")))
        return int(reply.get("rc", 1))
    finally:
        conn.close()


def _waiting(stream: io.BufferedReader, server_pid: int) -> dict[str, Any] | None:
    """The server's answer; a first Ctrl-C meanwhile asks it to stop the fork (and the answer
    still comes: exit 130), a second one leaves at once."""
    try:
        return _receive(stream)
    except KeyboardInterrupt:
        with contextlib.suppress(OSError):
            os.kill(server_pid, signal.SIGUSR1)
        return _receive(stream)


# --------------------------------------------------------------------------- server


def preload() -> None:
    """Import what a fork needs and build every event model's validator, once."""
    import scipy.sparse.csgraph  # noqa: F401  (the shortest paths)

    import adapters.sim  # noqa: F401
    import corelnav.backends  # noqa: F401
    import corelnav.providers  # noqa: F401
    import engine.diff  # noqa: F401
    import engine.policies.presets  # noqa: F401
    import engine.snapshots  # noqa: F401
    import engine.whatif  # noqa: F401
    from engine.events.types import EVENT_BY_NAME

    for cls in EVENT_BY_NAME.values():
        cls.model_rebuild(force=True)


def _listen(path: Path) -> socket.socket:
    import socket

    if not hasattr(socket, "SO_PEERCRED"):
        raise ServeError("corelnav serve needs Linux (SO_PEERCRED: it checks that a client is this user)")
    if path.exists():
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(str(path))
        except OSError:
            path.unlink()  # left by a server that is gone
        else:
            raise ServeError(f"{path}: a corelnav server already answers there")
        finally:
            probe.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    old = os.umask(0o177)  # the socket is created 0600: only this user may connect
    try:
        sock.bind(str(path))
    except OSError as e:
        sock.close()
        raise ServeError(f"{path}: cannot listen there ({e})") from None
    finally:
        os.umask(old)
    sock.listen(8)
    return sock


def _on_usr1(_sig: int, frame: FrameType | None) -> None:
    """A client's Ctrl-C: stop the fork in progress as Ctrl-C stops a local one (none: ignored)."""
    if _ACTIVE:
        from corelnav.errors import _interrupt

        _interrupt(signal.SIGINT, frame)


@contextlib.contextmanager
def _as_client(request: dict[str, Any]) -> Iterator[tuple[io.StringIO, io.StringIO]]:
    """The client's working directory and environment, and buffers for what is printed."""
    global _ACTIVE
    cwd, env = os.getcwd(), dict(os.environ)
    out, err = io.StringIO(), io.StringIO()
    try:
        os.chdir(str(request["cwd"]))
        os.environ.clear()
        os.environ.update({str(k): str(v) for k, v in dict(request["env"]).items()})
        _ACTIVE = True
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            yield out, err
    finally:
        _ACTIVE = False
        os.environ.clear()
        os.environ.update(env)
        os.chdir(cwd)


def run_request(request: dict[str, Any]) -> dict[str, Any]:
    """Run one handed-over command; what it printed and its exit code."""
    from corelnav.cli import main

    argv = [str(a) for a in request["argv"]]
    rc = 0
    with _as_client(request) as (out, err):
        try:
            main.main(args=argv, prog_name="corelnav", standalone_mode=True)
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        except Exception:  # a bug: the client shows its traceback, the server goes on
            traceback.print_exc()
            rc = 1
    return {"rc": rc, "stdout": out.getvalue(), "stderr": err.getvalue()}


def _handle(conn: socket.socket, fingerprint: str, note: Callable[[str], None]) -> None:
    _pid, uid = _peer(conn)
    if uid != os.getuid():
        return
    conn.settimeout(30.0)  # the request arrives at once; a client that sends nothing is dropped
    stream = conn.makefile("rb")
    request = _receive(stream)
    if request is None:
        return
    conn.settimeout(None)
    argv = [str(a) for a in request.get("argv", [])]
    if request.get("fingerprint") != fingerprint:
        _send(conn, {"refused": "runs another version of corelnav's code (restart it)"})
        return
    if not any(a in SERVED for a in argv):
        _send(conn, {"refused": f"runs only {', '.join(SERVED)}"})
        return
    reply = run_request(request)
    note(f"{' '.join(argv)} -> exit {reply['rc']}")
    with contextlib.suppress(OSError):  # the client may have gone (a second Ctrl-C)
        _send(conn, reply)


def serve(path: Path, idle_timeout_s: float, note: Callable[[str], None]) -> str:
    """Serve forks on ``path`` until idle for ``idle_timeout_s`` (0: forever) or Ctrl-C while
    idle; returns why it stopped."""
    global SERVING
    from corelnav.fingerprint import source_fingerprint

    SERVING = True
    fingerprint = source_fingerprint()
    sock = _listen(path)
    previous = signal.signal(signal.SIGUSR1, _on_usr1)
    previous_term = signal.signal(signal.SIGTERM, signal.default_int_handler)  # a `kill` stops it as Ctrl-C does
    try:
        preload()
        sock.settimeout(idle_timeout_s if idle_timeout_s > 0 else None)
        note(f"serving {', '.join(SERVED)} on {path} (pid {os.getpid()}, code {fingerprint[:12]}); Ctrl-C to stop")
        while True:
            try:
                conn, _ = sock.accept()
            except TimeoutError:
                return f"idle for {idle_timeout_s:g} s"
            except KeyboardInterrupt:
                return "interrupted"
            with conn:
                try:
                    _handle(conn, fingerprint, note)
                except (OSError, ValueError) as e:  # a client that went away or sent garbage
                    note(f"dropped a request: {type(e).__name__}: {e}")
    finally:
        signal.signal(signal.SIGUSR1, previous)
        signal.signal(signal.SIGTERM, previous_term)
        sock.close()
        with contextlib.suppress(OSError):
            path.unlink()
        SERVING = False
