"""The command line defers numpy's unused submodules: importing scipy.sparse no longer runs
them, and the first use of one runs it as a normal import would have."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "golden" / "relational-4-no-crossnode.mcap"


#: a program's start: the command line run on its arguments, which must succeed
RUN_CLI = (
        "import sys\n"
        "from corelnav.cli import main\n"
        "try:\n"
        "    main(sys.argv[1:], prog_name='corelnav')\n"
        "except SystemExit as e:\n"
        "    assert not e.code, e.code\n"
)


def _run(code: str, *args: str) -> list[str]:
    p = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return p.stdout.strip().splitlines()


def test_scipy_sparse_leaves_the_deferred_modules_unexecuted_until_used() -> None:
    code = (
        "import sys\n"
        "from corelnav.deferred_imports import DEFERRED, defer\n"
        "defer()\n"
        "import numpy as np\n"
        "from scipy.sparse.csgraph import dijkstra\n"
        "print(sorted(n for n in DEFERRED if n in sys.modules))\n"
        "print(sorted(type(sys.modules[n]).__name__ for n in DEFERRED if n in sys.modules))\n"
        # first use: the real module, working
        "np.testing.assert_array_equal(np.arange(3), [0, 1, 2])\n"
        "print(int(np.ma.masked_less(np.arange(4), 2).count()))\n"
        "print(np.polynomial.Polynomial([1, 2])(3.0))\n"
        "print(type(sys.modules['numpy.testing']).__name__, hasattr(sys.modules['numpy.f2py'], 'run_main'))\n"
    )
    names, kinds, count, value, used = _run(code)
    assert names == repr(sorted({"numpy.f2py", "numpy.testing", "numpy.ma", "numpy.polynomial"}))
    assert kinds == repr(["_LazyModule"] * 4)  # imported, not executed
    assert (count, value) == ("2", "7.0")
    assert used == "module True"


def test_without_defer_scipy_sparse_executes_them() -> None:
    # what defer() is for: numpy 2's `from numpy import *` in scipy's array-API layer
    code = (
        "import sys, types\n"
        "from scipy.sparse.csgraph import dijkstra\n"
        "print(all(type(sys.modules.get(n)) is types.ModuleType for n in ('numpy.f2py', 'numpy.testing')))\n"
    )
    assert _run(code) == ["True"]


def test_the_command_line_defers_them_before_a_command_imports_numpy() -> None:
    code = RUN_CLI + (
        "print('scipy.sparse' in sys.modules, type(sys.modules['numpy.f2py']).__name__)\n"
    )
    out = _run(code, "replay", str(GOLDEN), "--check")
    assert out[-1] == "True _LazyModule"


# --------------------------------------------------------------------------- pydantic's plugin loader


def _with_plugins(setting: str, then: str, before: str = "") -> str:
    """A program: ``before``, PYDANTIC_DISABLE_PLUGINS set to ``setting``, ``defer()``, a
    first model built (``M``), then ``then``."""
    return (
        "import os, sys\n" + before +
        f"os.environ['PYDANTIC_DISABLE_PLUGINS'] = {setting!r}\n"
        "from corelnav.deferred_imports import defer, real_module\n"
        "defer()\n"
        "import pydantic\n"
        "class M(pydantic.BaseModel):\n"
        "    x: int\n" + then
    )


def test_with_plugins_off_the_stand_in_loader_answers_none_and_reads_no_entry_point() -> None:
    then = (
        "print(M(x=1).x, 'importlib.metadata' in sys.modules)\n"
        "loader = sys.modules['pydantic.plugin._loader']\n"
        "print(loader.__spec__.origin is None, tuple(loader.get_plugins()))\n"
        "print(tuple(real_module('pydantic.plugin._loader').get_plugins()))\n"  # the real loader says the same
        # any other name is the real module's
        "print(loader.PYDANTIC_ENTRY_POINT_GROUP, 'importlib.metadata' in sys.modules)\n"
    )
    for off in ("__all__", "1", "true"):
        assert _run(_with_plugins(off, then)) == ["1 False", "True ()", "()", "pydantic True"]


def test_with_plugins_on_the_real_loader_is_imported_and_reads_the_entry_points() -> None:
    then = (
        "print(M(x=1).x, sys.modules['pydantic.plugin._loader'].__spec__.origin.endswith('_loader.py'))\n"
        "print('importlib.metadata' in sys.modules)\n"
    )
    assert _run(_with_plugins("", then)) == ["1 True", "True"]


def test_the_stand_in_asks_the_real_loader_once_plugins_are_switched_on() -> None:
    before = (
        "import importlib.metadata as md\n"
        "scans = []\n"
        "real = md.entry_points\n"
        "md.entry_points = lambda *a, **k: (scans.append(k.get('group')), real(*a, **k))[1]\n"
    )
    then = (
        "print(scans)\n"
        "os.environ['PYDANTIC_DISABLE_PLUGINS'] = 'some-other-plugin'\n"
        "class N(pydantic.BaseModel):\n"
        "    y: int\n"
        "print(scans)\n"
    )
    assert _run(_with_plugins("__all__", then, before)) == ["[]", "['pydantic']"]


# --------------------------------------------------------------------------- scipy's graph Laplacian


def test_csgraph_loads_no_sparse_linalg_until_its_laplacian_is_called() -> None:
    code = (
        "import sys\n"
        "import numpy as np\n"
        "from corelnav.deferred_imports import defer\n"
        "if sys.argv[1] == 'defer':\n"
        "    defer()\n"
        "from scipy.sparse.csgraph import dijkstra, laplacian\n"
        "import scipy.sparse.csgraph._laplacian as module\n"
        "print(dijkstra(np.array([[0.0, 2.0], [2.0, 0.0]]), indices=0).tolist(), 'scipy.sparse.linalg' in sys.modules)\n"
        "print(laplacian(np.array([[0, 1, 0], [1, 0, 3], [0, 3, 0]])).tolist(), 'scipy.sparse.linalg' in sys.modules)\n"
        "print(module.LinearOperator.__name__)\n"  # any other name: the real module's
    )
    deferred, plain = _run(code, "defer"), _run(code, "plain")
    assert deferred[0] == "[0.0, 2.0] False"
    assert deferred[1] == "[[1, -1, 0], [-1, 4, -3], [0, -3, 3]] True"
    assert [line.rsplit(" ", 1)[0] for line in deferred] == [line.rsplit(" ", 1)[0] for line in plain]
    assert plain[0].endswith("True")  # what the stand-in is for
    assert deferred[2] == "LinearOperator"


# --------------------------------------------------------------------------- after_import


def test_after_import_runs_once_the_module_is_imported_and_at_once_if_it_is() -> None:
    code = (
        "import sys\n"
        "from corelnav.deferred_imports import after_import\n"
        "said = []\n"
        "after_import('colorsys', lambda: said.append(('colorsys', 'colorsys' in sys.modules)))\n"
        "after_import('colorsys', lambda: said.append(('second', sys.modules['colorsys'].rgb_to_hsv(1, 0, 0)[2])))\n"
        "print(said)\n"
        "import colorsys\n"
        "import colorsys\n"  # once
        "print(said, colorsys.hsv_to_rgb(0, 0, 1))\n"
        "after_import('os', lambda: said.append('os'))\n"  # imported already: now
        "print(said[-1])\n"
    )
    assert _run(code) == ["[]", "[('colorsys', True), ('second', 1)] (1, 1, 1)", "os"]


def test_the_command_line_configures_logging_when_something_imports_it(tmp_path: Path) -> None:
    """``inspect`` imports no ``logging``; a module that imports it later logs in the command line's format."""
    code = RUN_CLI + (
        "print('logging' in sys.modules)\n"
        "import logging\n"
        "logging.getLogger('corelnav.later').warning('said after the command')\n"
        "logging.getLogger('corelnav.later').info('not at the default level')\n"
    )
    p = subprocess.run([sys.executable, "-c", code, "inspect", str(GOLDEN)], capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env={**os.environ, "CORELNAV_NO_SERVE": "1", "CORELNAV_CACHE_DIR": str(tmp_path / "cache")})
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().splitlines()[-1] == "False"
    assert p.stderr.strip().splitlines() == [p.stderr.strip().splitlines()[0]], p.stderr
    assert p.stderr.strip().endswith(" WARNING corelnav.later: said after the command"), p.stderr
