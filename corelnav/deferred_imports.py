"""numpy submodules that the command line loads only when something uses them.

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
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from collections.abc import Sequence
from types import ModuleType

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


def defer() -> None:
    """Install the lazy finder (once per process)."""
    if not any(isinstance(f, _LazyFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _LazyFinder())
