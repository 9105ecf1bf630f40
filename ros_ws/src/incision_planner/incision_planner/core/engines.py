"""The rollout engines by name: one registry read by the CLI (``--engine``), the workers (``engine``) and the bench.

An engine is a function ``(scene, p_c (3,) base frame m, settings) -> RolloutResult``. Both give the same
outcomes and F to rounding (``tests/core/test_fast_engine.py``): ``reference`` evaluates the paper's equations one
by one (``rollout.simulate_candidate``), ``fast`` runs the same per-step loop compiled with numba (``fast/``).

Every engine of the registry ends with :func:`check_arm`: the checks of the arm itself (joint position and
velocity limits, arm-body and self collision) on the rollout's recorded trajectory, one implementation for both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from .chain import ChainSpec, ToolChain
from .collision import collision_report
from .limits import limit_report
from .model import Outcome, RolloutResult, Scene, SimulationSettings
from .reference_engine import simulate_candidate

__all__ = ["ENGINES", "RolloutFunction", "check_arm", "fast_checked_rollout", "reference_rollout", "rollout_engine"]

# (scene, incision point (3,), settings) -> RolloutResult.
RolloutFunction = Callable[[Scene, np.ndarray, SimulationSettings], RolloutResult]

_CHAINS: dict[Any, Any] = {}


def _chain(spec: ChainSpec) -> ToolChain:
    """The chain of ``spec``, built once per process."""
    chain = _CHAINS.get(spec)
    if chain is None:
        chain = _CHAINS[spec] = spec.build()
    return chain


def check_arm(scene: Scene, settings: SimulationSettings, result: RolloutResult) -> RolloutResult:
    """``result`` with the arm's limit margins, excluded at the first recorded sample that breaks a check.

    The checks (on ``result.joint_positions``, every ``settings.record_every`` steps): the arm joints within
    their position limits (``check_joint_limits``) and velocity limits (``check_velocity_limits``), no arm link
    inside the scene's body mesh, no two non-adjacent arm links in contact (``self_collision``). A check that
    fails at a sample before the rollout's own end (or anywhere in a feasible rollout) sets the outcome and the
    reason text; the per-step sets and ``steps_done`` stay the rollout's.
    """
    positions = result.joint_positions
    if not len(positions):
        return result
    chain = _chain(settings.chain)
    n, stride = chain.n, settings.record_every
    limits = limit_report(result.times, positions[:, :n], chain.lower_limits[:n], chain.upper_limits[:n],
                          chain.arm_velocity_limits)
    found: list[tuple[int, Outcome, str]] = []
    if settings.check_joint_limits and limits.position_violation is not None:
        k, i = limits.position_violation
        found.append((k, Outcome.JOINT_LIMIT,
                      f"{chain.arm_joint_names[i]} at {positions[k, i]:.4f} rad is outside its limits "
                      f"[{chain.lower_limits[i]:.4f}, {chain.upper_limits[i]:.4f}] rad"))
    if settings.check_velocity_limits and limits.velocity_violation is not None:
        k, i = limits.velocity_violation
        speed = abs(positions[k, i] - positions[k - 1, i]) / (result.times[k] - result.times[k - 1])
        found.append((k, Outcome.JOINT_VELOCITY_LIMIT,
                      f"{chain.arm_joint_names[i]} moves at {speed:.4f} rad/s, beyond its limit "
                      f"{chain.arm_velocity_limits[i]:.4f} rad/s"))
    contacts = collision_report(chain, positions, scene.body_vertices, scene.body_faces, settings.self_collision)
    if contacts.body_sample is not None:
        found.append((contacts.body_sample, Outcome.ARM_BODY_COLLISION,
                      f"arm link {contacts.body_link} enters the body mesh"))
    if contacts.self_sample is not None:
        a, b = contacts.self_links
        found.append((contacts.self_sample, Outcome.SELF_COLLISION, f"arm links {a} and {b} touch"))
    result = replace(result, joint_limit_margin_rad=limits.position_margin_rad,
                     joint_velocity_margin_rad_s=limits.velocity_margin_rad_s)
    if not found:
        return result
    k, outcome, text = min(found, key=lambda item: item[0])
    step = k * stride
    if not result.feasible and step >= result.steps_done:
        return result  # the rollout's own exclusion came first
    return replace(result, outcome=outcome, reason_text=f"step {step} (t = {result.times[k]:.3f} s): {text}")


def reference_rollout(scene: Scene, point: np.ndarray, settings: SimulationSettings) -> RolloutResult:
    """The reference engine, with the chain built once per process and per chain spec, and :func:`check_arm`."""
    return check_arm(scene, settings, simulate_candidate(_chain(settings.chain), scene, point, settings))


def fast_checked_rollout(scene: Scene, point: np.ndarray, settings: SimulationSettings) -> RolloutResult:
    """The compiled engine followed by :func:`check_arm` (module level, so worker processes can unpickle it)."""
    from .fast import fast_rollout

    return check_arm(scene, settings, fast_rollout(scene, point, settings))


def _fast() -> RolloutFunction:
    """The compiled engine (with :func:`check_arm`); the reference when it cannot be imported (without numba)."""
    try:
        from . import fast  # noqa: F401  (numba is there)
    except ImportError:
        return reference_rollout
    return fast_checked_rollout


# name -> a function returning the engine (lazy: the fast engine imports numba).
ENGINES: dict[str, Callable[[], RolloutFunction]] = {"fast": _fast, "reference": lambda: reference_rollout}


def rollout_engine(name: str) -> RolloutFunction:
    """The rollout function of the engine ``name`` (a key of :data:`ENGINES`)."""
    if name not in ENGINES:
        raise ValueError(f"engine: expected one of {', '.join(map(repr, ENGINES))}, got {name!r}")
    return ENGINES[name]()
