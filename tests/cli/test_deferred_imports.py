"""The command line defers numpy's unused submodules: importing scipy.sparse no longer runs
them, and the first use of one runs it as a normal import would have."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "golden" / "relational-4-no-crossnode.mcap"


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
    code = (
        "import sys\n"
        "from corelnav.cli import main\n"
        "try:\n"
        "    main(sys.argv[1:], prog_name='corelnav')\n"
        "except SystemExit as e:\n"
        "    assert not e.code, e.code\n"
        "print('scipy.sparse' in sys.modules, type(sys.modules['numpy.f2py']).__name__)\n"
    )
    out = _run(code, "replay", str(GOLDEN), "--check")
    assert out[-1] == "True _LazyModule"
