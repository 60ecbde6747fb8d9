"""CoRelNav's command line (``corelnav``), its composition root and the bench harness.

The distribution ``corelnav`` installs three top-level packages, as the design's layout
fixes them: ``corelnav`` (this one), ``engine`` and ``adapters``.
"""

from typing import Any

__all__ = ["__version__"]


def __getattr__(name: str) -> Any:
    """``corelnav.__version__``, read on first use: the metadata lookup costs start-up time."""
    if name == "__version__":
        from engine.version import ENGINE_VERSION

        return ENGINE_VERSION
    raise AttributeError(f"module 'corelnav' has no attribute {name!r}")
