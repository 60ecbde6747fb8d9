"""Imports the command line defers or stands in for: numpy submodules loaded on first use,
stand-ins for pydantic's plugin loader and scipy's graph Laplacian, and ``after_import``.

Why: scipy's array-API layer (imported with ``scipy.sparse``, whose shortest paths the
policies and the simulator use) copies every public name of numpy, and numpy 2 lists its
lazily loaded submodules among them, so merely importing ``scipy.sparse`` executed
``numpy.f2py`` (a Fortran wrapper generator), ``numpy.testing`` (with ``unittest``),
``numpy.ma`` and ``numpy.polynomial``: about 0.18 s of a ``corelnav whatif`` start on this
machine, for modules no command uses (issue 12).

``defer()`` puts a finder first on ``sys.meta_path`` that hands those four modules to
:class:`importlib.util.LazyLoader`: importing one creates the module object without
running its code, and the first attribute read on it runs the code, exactly as a
normal import would have. Nothing else changes: a module already imported is left
alone, and every other import goes to the usual finders. (Python 3.11's lazy loading
is not thread-safe on that first attribute read; nothing reads these modules from
several threads.)

It also stands in for pydantic's plugin loader while plugins are disabled
(``PYDANTIC_DISABLE_PLUGINS`` is ``__all__``, ``1`` or ``true``, as the command line sets it
unless the user chose otherwise). The first model pydantic builds imports
``pydantic.plugin._loader``, whose first line imports ``importlib.metadata`` (with
``email``, ``zipfile`` and ``csv``: about 20 ms, a fifteenth of a first ``corelnav
inspect``, issue 12) only to find, in ``get_plugins``, that plugins are off. The stand-in's
``get_plugins`` returns what pydantic's returns then, nothing, and hands every other
call and attribute to the real module, loaded on that first use: if the variable
changes while the process runs, or a pydantic version reads another name, the real
loader answers. In the same way ``scipy.sparse.csgraph._laplacian`` is stood in for:
``scipy.sparse.csgraph`` imports it, and with it ``scipy.sparse.linalg`` (about 60 ms of
every command that plans: ``run``, ``whatif``, ``replay --check``), for a function no
command calls; the stand-in's ``laplacian`` loads both on its first call.

``after_import(name, fn)`` runs ``fn`` once module ``name`` is imported (at once if it is
already): the command line configures ``logging`` so, only in a process that imports it.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from functools import cache
from types import ModuleType
from typing import Any

#: executed by ``import scipy.sparse`` under numpy 2, used by no command
DEFERRED = frozenset({"numpy.f2py", "numpy.testing", "numpy.ma", "numpy.polynomial"})


class _LazyFinder:
    """Finds the modules of :data:`DEFERRED` as the path finder does, with a lazy loader
    (a meta path finder by protocol: ``importlib.abc`` costs more to import than it saves)."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in DEFERRED:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path, target)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        spec.loader = importlib.util.LazyLoader(spec.loader)
        return spec


#: pydantic's plugin loader, and the values of its variable with which it loads no plugin
#: (``pydantic.plugin._loader.get_plugins`` returns ``()`` for these before reading anything)
PLUGIN_LOADER = "pydantic.plugin._loader"
PLUGINS_OFF = ("__all__", "1", "true")
#: scipy's graph Laplacian, imported by ``scipy.sparse.csgraph`` (whose shortest paths the
#: policies use) with ``scipy.sparse.linalg``, which nothing else of corelnav needs
LAPLACIAN = "scipy.sparse.csgraph._laplacian"


def _plugins_off() -> bool:
    return os.environ.get("PYDANTIC_DISABLE_PLUGINS") in PLUGINS_OFF


@cache
def real_module(name: str) -> ModuleType:
    """Module ``name`` as its own code makes it, executed apart from ``sys.modules``: what a
    stand-in hands calls and names to."""
    package = importlib.import_module(name.rpartition(".")[0])
    spec = importlib.machinery.PathFinder.find_spec(name, package.__path__)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot find {name}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _get_plugins() -> Iterable[Any]:
    """``pydantic.plugin._loader.get_plugins``: none while plugins are off, else the real answer."""
    if _plugins_off():
        return ()
    plugins: Iterable[Any] = real_module(PLUGIN_LOADER).get_plugins()
    return plugins


def _laplacian(*args: Any, **kwargs: Any) -> Any:
    """``scipy.sparse.csgraph.laplacian``: its module, and ``scipy.sparse.linalg``, loaded on the first call."""
    return real_module(LAPLACIAN).laplacian(*args, **kwargs)


#: module -> (whether to stand in for it now, the names the stand-in defines itself)
STAND_INS: dict[str, tuple[Callable[[], bool], dict[str, Any]]] = {
    PLUGIN_LOADER: (_plugins_off, {"get_plugins": _get_plugins}),
    LAPLACIAN: (lambda: True, {"laplacian": _laplacian}),
}


class _StandIn:
    """The loader of a stand-in module: its own names, and a module ``__getattr__`` that
    hands any other to the real module (a loader by protocol, as ``_LazyFinder`` is a finder)."""

    def __init__(self, names: dict[str, Any]) -> None:
        self.names = names

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> None:
        return None  # the default module object

    def exec_module(self, module: ModuleType) -> None:
        name = module.__name__

        def real_attribute(attr: str) -> Any:
            if attr.startswith("__"):
                raise AttributeError(attr)
            return getattr(real_module(name), attr)

        for key, value in self.names.items():
            setattr(module, key, value)
        module.__getattr__ = real_attribute  # type: ignore[method-assign]


class _StandInFinder:
    """Finds a module of :data:`STAND_INS` as its stand-in, where it applies (else: not at all)."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        entry = STAND_INS.get(fullname)
        if entry is None or not entry[0]():
            return None
        return importlib.machinery.ModuleSpec(fullname, _StandIn(entry[1]))  # type: ignore[arg-type]


#: what runs after a module's first import (``after_import``), in the order given
_AFTER: dict[str, list[Callable[[], None]]] = {}


class _ThenRun:
    """A module's own loader, then the functions waiting for it (a loader by protocol)."""

    def __init__(self, loader: Any) -> None:
        self.loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        module: ModuleType | None = self.loader.create_module(spec)
        return module

    def exec_module(self, module: ModuleType) -> None:
        self.loader.exec_module(module)
        for fn in _AFTER.pop(module.__name__, []):
            fn()


class _AfterImportFinder:
    """Finds a module that functions wait for as the other finders do, its loader wrapped."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in _AFTER:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec: importlib.machinery.ModuleSpec | None = finder.find_spec(fullname, path, target)
            if spec is not None:
                if spec.loader is not None and hasattr(spec.loader, "exec_module"):
                    spec.loader = _ThenRun(spec.loader)  # type: ignore[assignment]
                return spec
        return None


def after_import(name: str, fn: Callable[[], None]) -> None:
    """Run ``fn`` now if module ``name`` is imported, else right after its first import."""
    if name in sys.modules:
        fn()
        return
    _AFTER.setdefault(name, []).append(fn)
    if not any(isinstance(f, _AfterImportFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterImportFinder())


def defer() -> None:
    """Install the lazy finder and the stand-ins' (once per process)."""
    for finder in (_LazyFinder, _StandInFinder):
        if not any(isinstance(f, finder) for f in sys.meta_path):
            sys.meta_path.insert(0, finder())
