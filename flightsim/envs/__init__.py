"""RL environments on the physics core: P2D (the paper's 2D maps) and Course3D (JSBSim checkpoint course).

Import this subpackage on its own: it needs gymnasium and pettingzoo, which the core does not.
``make(name, scenario=..., **options)`` builds a PettingZoo ParallelEnv; ``make_batched`` the
array API for training (see :mod:`flightsim.envs.api`).
"""

from __future__ import annotations

import importlib
from typing import Any

# name -> (module, ParallelEnv class, batched class)
REGISTRY: dict[str, tuple[str, str, str]] = {
    "p2d": ("flightsim.envs.p2d", "P2DParallelEnv", "P2DBatched"),
    "course3d": ("flightsim.envs.course3d", "Course3DParallelEnv", "Course3DBatched"),
}


def _load(name: str, which: int) -> Any:
    if name not in REGISTRY:
        raise ValueError(f"unknown environment {name!r}; expected one of: {', '.join(sorted(REGISTRY))}")
    entry = REGISTRY[name]
    module = importlib.import_module(entry[0])
    return getattr(module, entry[which])


def make(name: str, scenario: Any = None, **options: Any) -> Any:
    """A PettingZoo ParallelEnv: ``make("p2d", scenario="scenarios/p2d/map01_n6.toml")``."""
    return _load(name, 1)(scenario=scenario, **options)


def make_batched(name: str, scenario: Any = None, num_envs: int = 1, **options: Any) -> Any:
    """A :class:`flightsim.envs.api.BatchedEnv` stepping ``num_envs`` copies of the swarm with arrays."""
    return _load(name, 2)(scenario=scenario, num_envs=num_envs, **options)
