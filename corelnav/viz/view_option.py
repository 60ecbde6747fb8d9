"""The ``--view MODE`` option of ``corelnav run`` and ``live``: its values, parsed.

Kept apart from :mod:`corelnav.viz.live` (the viewer: sockets, subprocesses, Rerun) so
that the command line defines the option without importing the viewer: ``corelnav
--help`` and the reading commands load only this (issue 12, start-up). Everything here
is re-exported by :mod:`corelnav.viz.live`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, TypeVar
from urllib.parse import urlsplit

import click

LOOPBACK = "127.0.0.1"
DEFAULT_PORT = 9876
DEFAULT_URL = f"rerun+http://{LOOPBACK}:{DEFAULT_PORT}/proxy"

VIEW_HELP = (
    "Watch the run in Rerun as it goes, fed from the logged events: "
    "'spawn' opens a native viewer; "
    f"'connect[=URL]' streams to a running viewer or proxy (default {DEFAULT_URL}; a bare port means 127.0.0.1:PORT); "
    "'web' serves Rerun's web viewer and prints its URL, serving after the run until Ctrl-C. "
    "Servers bind 127.0.0.1 only. Needs the viz extra."
)

Mode = Literal["spawn", "connect", "web"]
F = TypeVar("F", bound=Callable[..., Any])


@dataclass(frozen=True)
class ViewTarget:
    mode: Mode
    #: the gRPC proxy URL to stream to (``connect``)
    url: str | None = None


def grpc_url(value: str) -> str:
    """``rerun+http://HOST:PORT/proxy`` from a URL or a bare port; ValueError when it is neither."""
    v = value.strip()
    if v.isdigit():
        port = int(v)
        if not 0 < port < 65536:
            raise ValueError(f"port {v} out of range")
        return f"rerun+http://{LOOPBACK}:{port}/proxy"
    parts = urlsplit(v)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https"):
        raise ValueError(f"expected a rerun://, rerun+http:// or rerun+https:// URL or a port, got {value!r}")
    try:
        port_ok = parts.port is not None or parts.scheme != "rerun+http"  # rerun:// is rerun+https://, port 443
    except ValueError:
        port_ok = False
    if not parts.hostname or not port_ok:
        raise ValueError(f"{value!r}: expected HOST:PORT")
    if parts.path.rstrip("/") != "/proxy":
        raise ValueError(f"{value!r}: the path must be /proxy")
    return v


def parse_view(value: str) -> ViewTarget:
    v = value.strip()
    if v in ("spawn", "web"):
        return ViewTarget(v)  # type: ignore[arg-type]
    if v == "connect":
        return ViewTarget("connect", DEFAULT_URL)
    if v.startswith("connect="):
        return ViewTarget("connect", grpc_url(v.split("=", 1)[1]))
    raise ValueError(f"expected spawn, connect, connect=URL or web, got {value!r}")


class ViewModeType(click.ParamType):
    name = "mode"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> ViewTarget:
        if isinstance(value, ViewTarget):
            return value
        try:
            return parse_view(str(value))
        except ValueError as e:
            self.fail(str(e), param, ctx)


def view_option(f: F) -> F:
    """The ``--view MODE`` option of ``run`` and ``live`` (value: a :class:`ViewTarget` or None)."""
    return click.option("--view", "view", type=ViewModeType(), default=None, metavar="MODE", help=VIEW_HELP)(f)
