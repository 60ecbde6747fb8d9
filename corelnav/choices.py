"""Names the command line offers as ``click.Choice`` s, in a module that imports nothing.

The sources of truth are heavy to import (``engine.policies.presets`` pulls in every
policy stage and SciPy; ``adapters.sim.episodes`` the simulator), and ``corelnav
--help`` should not pay for them. ``tests/cli/test_cli_options.py`` checks these
tuples equal the sources, so a preset or suite added there and not here fails a test.
"""

from __future__ import annotations

#: ``engine.policies.presets.PRESETS``, in its order (the paper's method first)
PRESETS: tuple[str, ...] = (
    "corelnav",
    "greedy",
    "cost-utility",
    "no-joint",
    "single-agent",
    "no-crossnode",
    "embedding",
    "co-navgpt",
    "vln-game-dual",
)

#: ``engine.policies.config.TasksConfig.protocol``
PROTOCOLS: tuple[str, ...] = ("pool", "sequential")

#: ``adapters.sim.episodes.SUITES``
SUITES: tuple[str, ...] = (
    "objnav2",
    "mixed",
    "relational",
    "four-task",
    "objnav2-large",
    "mixed-large",
    "relational-large",
)

#: ``engine.mission.ModelsSpec.embedder``
EMBEDDERS: tuple[str, ...] = ("minilm", "hash")
