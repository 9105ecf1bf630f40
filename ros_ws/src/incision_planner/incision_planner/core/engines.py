"""The rollout engines by name: one registry read by the CLI (``--engine``), the workers (``engine``) and the bench.

An engine is a function ``(scene, p_c (3,) base frame m, settings) -> RolloutResult``. Both give the same
outcomes and F to rounding (``tests/test_fast_engine.py``): ``reference`` evaluates the paper's equations one
by one (``rollout.simulate_candidate``), ``fast`` runs the same per-step loop compiled with numba (``fast/``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .rollout import RolloutResult, SimulationSettings, simulate_candidate
from .scene import Scene

__all__ = ["ENGINES", "RolloutFunction", "reference_rollout", "rollout_engine"]

# (scene, incision point (3,), settings) -> RolloutResult.
RolloutFunction = Callable[[Scene, np.ndarray, SimulationSettings], RolloutResult]

_CHAINS: dict[Any, Any] = {}


def reference_rollout(scene: Scene, point: np.ndarray, settings: SimulationSettings) -> RolloutResult:
    """The reference engine, with the chain built once per process and per chain spec."""
    chain = _CHAINS.get(settings.chain)
    if chain is None:
        chain = _CHAINS[settings.chain] = settings.chain.build()
    return simulate_candidate(chain, scene, point, settings)


def _fast() -> RolloutFunction:
    """The compiled engine; the reference when it cannot be imported (e.g. without numba)."""
    try:
        from .fast import fast_rollout
    except ImportError:
        return reference_rollout
    return fast_rollout


# name -> a function returning the engine (lazy: the fast engine imports numba).
ENGINES: dict[str, Callable[[], RolloutFunction]] = {"fast": _fast, "reference": lambda: reference_rollout}


def rollout_engine(name: str) -> RolloutFunction:
    """The rollout function of the engine ``name`` (a key of :data:`ENGINES`)."""
    if name not in ENGINES:
        raise ValueError(f"engine: expected one of {', '.join(map(repr, ENGINES))}, got {name!r}")
    return ENGINES[name]()
