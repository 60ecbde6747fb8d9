"""The command line's one user-error type and the one list of exceptions mapped to it.

DESIGN.md's exit codes: 0 success; 1 a check failed (:class:`CheckFailed`); 2 bad input
(:class:`UserError`): one line on stderr, ``corelnav: error: ...``, naming the file, the
field and what was expected, with no traceback unless ``--debug``; 130 interrupted
(Ctrl-C, or SIGTERM inside :func:`signals_as_interrupt`): one line, ``corelnav:
interrupted`` (:class:`Interrupted`), never 1, which would say that a check failed.

Library code raises its own exceptions (``MissionError``, ``LogError`` ...); the
commands do not catch them one by one. :class:`Command` and :class:`Group` (the
``cls=`` of every ``corelnav`` command) turn any exception whose type is in
:data:`USER_ERRORS` into a :class:`UserError`. The list names each type by module and
class and is resolved against ``sys.modules`` only, so it imports nothing: an exception
of a type whose module was never imported cannot have been raised, and ``corelnav
--help`` stays free of the engine's imports. ``tests/cli`` checks every entry resolves.
"""

from __future__ import annotations

import functools
import signal
import sys
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import IO, Any

import click

#: (module, class) of every exception that is the user's input being wrong
USER_ERRORS: tuple[tuple[str, str], ...] = (
    ("engine.mission", "MissionError"),                # a mission file: missing, not JSON, a bad field
    ("engine.policies.config", "ConfigKeyError"),      # --set KEY=VALUE: unknown key or bad value
    ("engine.policies.presets", "UnknownPreset"),      # --policy / --methods
    ("engine.events.log", "LogError"),                 # a log: missing, empty, not MCAP
    ("engine.outputs", "OutputError"),                 # --out: an input, another writer's, a device, unwritable
    ("engine.events.upcast", "SchemaVersionError"),    # a log from a newer engine
    ("engine.gateway", "ReplayMiss"),                  # a log that lacks a model answer its replay needs
    ("engine.mission", "ModelConfigError"),            # no/bad LLM endpoint or key (--llm-url, models.toml, the key's env var)
    ("corelnav.bench.store", "StoreError"),            # --db: a results store that cannot be opened (password masked)
    ("corelnav.bench.runner", "SchedulerError"),       # --scheduler: malformed, or no Dask scheduler answers there
    ("engine.whatif", "ForkError"),                    # --from-tick beyond the log, a world that no longer matches
    ("engine.vocabulary", "UnknownCategory"),          # a category the vocabulary lacks
    ("adapters.models.parser", "ParseError"),          # an instruction the rule parser cannot read
    ("adapters.robot.bridge", "RobotBridgeError"),     # robots that cannot be reached (endpoints are input)
    ("adapters.robot.bagread", "BagError"),            # a bag that cannot be read, or whose definitions the engine cannot
    ("corelnav.viz.figure", "FigureError"),            # --ticks of a figure beyond the log
)


class UserError(click.ClickException):
    """Bad input: exit 2 with one line on stderr."""

    exit_code = 2

    def show(self, file: IO[Any] | None = None) -> None:
        click.echo(f"corelnav: error: {self.message}", err=True)


class CheckFailed(click.ClickException):
    """A check failed (a divergence, a failed mission under ``--strict``): exit 1."""

    exit_code = 1

    def show(self, file: IO[Any] | None = None) -> None:
        click.echo(f"corelnav: {self.message}", err=True)


class Interrupted(click.ClickException):
    """Ctrl-C, SIGINT or SIGTERM: exit 130 (128 + SIGINT, the shell's convention) with one line."""

    exit_code = 130

    def __init__(self) -> None:
        super().__init__("interrupted")

    def show(self, file: IO[Any] | None = None) -> None:
        click.echo("corelnav: interrupted", err=True)


def _interrupt(_sig: int, _frame: FrameType | None) -> None:
    """SIGINT or SIGTERM: a running mission loop stops at its next safe point, between
    events (``engine.runtime.request_stop``), so that the event being logged is never torn;
    with no loop running, or at a second signal, a ``KeyboardInterrupt`` at once."""
    runtime = sys.modules.get("engine.runtime")  # not imported: no loop can be running
    request_stop = getattr(runtime, "request_stop", None)
    if request_stop is not None and request_stop():
        return
    raise KeyboardInterrupt


@contextmanager
def signals_as_interrupt() -> Iterator[None]:
    """Inside, SIGTERM stops what runs like Ctrl-C, and both wait for the event being
    logged: a run records ``MissionEnded(reason="interrupted")`` and closes its log.
    The previous handlers come back after; off the main thread (an embedding test
    runner) nothing changes."""
    previous: dict[signal.Signals, Any] = {}
    try:
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, _interrupt)
    except ValueError:  # not the main thread
        pass
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def interruptible(f: Callable[..., Any]) -> Callable[..., Any]:
    """A command callback during which SIGTERM is Ctrl-C (:func:`signals_as_interrupt`).

    For the commands that write a log as they go (``run``, ``whatif``, ``bench``): a ``kill``
    ends them like Ctrl-C, with ``MissionEnded(reason="interrupted")``, the log closed, exit
    130, and a signal during a mission loop waits for its next safe point (a bench's
    episode is then never recorded as failed by an interrupt torn into another error).
    Put it below the ``click`` decorators, right above the function.
    """

    @functools.wraps(f)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with signals_as_interrupt():
            return f(*args, **kwargs)

    return wrapper


def user_error_types() -> tuple[type[BaseException], ...]:
    """The classes of :data:`USER_ERRORS` whose modules are imported (no import happens)."""
    found: list[type[BaseException]] = []
    for module, name in USER_ERRORS:
        mod = sys.modules.get(module)
        cls = getattr(mod, name, None) if mod is not None else None
        if isinstance(cls, type) and issubclass(cls, BaseException):
            found.append(cls)
    return tuple(found)


def first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _debug(ctx: click.Context | None) -> bool:
    root = ctx.find_root() if ctx is not None else None
    return bool(root is not None and isinstance(root.obj, dict) and root.obj.get("debug"))


@contextmanager
def user_errors(ctx: click.Context | None = None) -> Iterator[None]:
    """Turn a user-error exception raised inside into :class:`UserError` (traceback with --debug),
    and an interrupt into :class:`Interrupted`."""
    try:
        yield
    except (click.ClickException, click.exceptions.Exit, click.Abort):
        raise
    except KeyboardInterrupt:
        if _debug(ctx):
            traceback.print_exc()
        raise Interrupted() from None
    except Exception as e:
        if not isinstance(e, user_error_types()):
            raise
        if _debug(ctx):
            traceback.print_exc()
        raise UserError(first_line(e)) from None


class Command(click.Command):
    """A command that maps user errors to exit 2 and interrupts to 130, under the ``corelnav``
    group or on its own."""

    def invoke(self, ctx: click.Context) -> Any:
        with user_errors(ctx):
            return super().invoke(ctx)


class Group(click.Group):
    """The ``corelnav`` group: user errors to exit 2, interrupts to 130; its subcommands are
    :class:`Command` s."""

    command_class = Command
    #: the arguments of the latest ``main`` call (``whatif`` hands them to ``corelnav serve``)
    invoked_args: list[str] = []

    def main(self, args: Any = None, *rest: Any, **kwargs: Any) -> Any:
        self.invoked_args = [str(a) for a in (sys.argv[1:] if args is None else args)]
        return super().main(args, *rest, **kwargs)

    def invoke(self, ctx: click.Context) -> Any:
        with user_errors(ctx):
            return super().invoke(ctx)
