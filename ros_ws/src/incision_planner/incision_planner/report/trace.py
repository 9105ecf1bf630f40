"""The tool's trace for one incision: the rollout re-simulated with the core, then forward kinematics per sample.

A plan (the plan.json schema) keeps scores, not trajectories, so the figure of the tool (paper Fig. 3) re-runs
the optimum's rollout with the scene's settings, keeping a joint state every few steps.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..core.chain import ToolChain
from ..core.engines import RolloutFunction, reference_rollout
from ..core.model import Scene

__all__ = ["Trace", "default_rollout", "optimal_trace", "trace_from_joint_positions"]

DEFAULT_SAMPLES = 250


@dataclass(frozen=True)
class Trace:
    """Positions of the tool over one rollout; base frame, metres.

    Attributes
    ----------
    point : (3,)  the incision point (RCM).
    times : (K,)  s.
    q : (K, n + m)  joint positions [q_k, q_a], radians.
    p_w : (K, 3)  wrist (start of the shaft).       p_s : (K, 3)  shaft end.
    link_ends : (K, m + 1, 3)  [p_s, p_1, ..., p_e] per sample.      p_e : (K, 3)  tip.
    candidate_id : int or None  which candidate of the plan.      index : (i, j) grid index or (-1, -1).
    outcome : str  the re-simulated rollout's outcome label (``"feasible"`` for a sound optimum).
    """

    point: np.ndarray
    times: np.ndarray
    q: np.ndarray
    p_w: np.ndarray
    p_s: np.ndarray
    link_ends: np.ndarray
    p_e: np.ndarray
    candidate_id: int | None = None
    index: tuple[int, int] = (-1, -1)
    outcome: str = "feasible"

    def __len__(self) -> int:
        return len(self.times)


def trace_from_joint_positions(
    chain: ToolChain, point: np.ndarray, times: np.ndarray, q: np.ndarray, **info: Any
) -> Trace:
    """Forward kinematics of every joint state ``q`` (K, n + m) -> a :class:`Trace` (``info``: its metadata)."""
    q = np.asarray(q, dtype=float).reshape(-1, chain.dof)
    states = [chain.kinematics(row) for row in q]
    m = chain.m

    def stack(name: str, shape: tuple[int, ...]) -> np.ndarray:
        if not states:
            return np.zeros((0, *shape))
        return np.array([getattr(s, name) for s in states], dtype=float)

    return Trace(
        point=np.asarray(point, dtype=float).reshape(3), times=np.asarray(times, dtype=float).reshape(-1), q=q,
        p_w=stack("p_w", (3,)), p_s=stack("p_s", (3,)), link_ends=stack("link_ends", (m + 1, 3)),
        p_e=stack("p_e", (3,)), **info,
    )


def default_rollout() -> RolloutFunction:
    """The fast engine when it imports (numba present), else the reference: both give the same trajectory."""
    try:
        from ..core.fast import fast_rollout
    except ImportError:
        return reference_rollout
    return fast_rollout


def optimal_trace(
    scene: Scene, plan: Mapping[str, Any], *, samples: int = DEFAULT_SAMPLES, rollout: RolloutFunction | None = None,
) -> Trace:
    """Re-simulate the plan's optimum on ``scene`` and return the tool's trace.

    Parameters
    ----------
    scene : Scene  the scene the plan was made on (its geometry and settings).
    plan : dict  the plan.json schema (``core.plan_document.plan_to_json``); its ``settings.dt`` / ``settings.steps``
        override the scene's so the trace is the rollout that was scored.
    samples : int  about how many joint states to keep (``record_every = steps // samples``).
    rollout : the engine (default :func:`default_rollout`).

    Raises
    ------
    ValueError  when the plan has no optimum or was made on another scene.
    """
    optimal = plan.get("optimal")
    if not optimal:
        raise ValueError("plan: no optimal candidate (no feasible candidate), nothing to trace")
    settings_json = plan.get("settings") or {}
    planned_on = settings_json.get("scene")
    if planned_on is not None and planned_on != scene.name:
        raise ValueError(f"plan: made on scene {planned_on!r}, not on {scene.name!r}")
    settings = scene.settings
    if settings_json.get("dt") is not None:
        settings = replace(settings, dt=float(settings_json["dt"]))
    if settings_json.get("steps") is not None:
        settings = replace(settings, steps=int(settings_json["steps"]))
    if samples < 1:
        raise ValueError(f"samples: must be >= 1, got {samples}")
    settings = replace(settings, record_every=max(1, math.ceil(settings.steps / samples)))
    point = np.asarray(optimal["point"], dtype=float).reshape(3)
    result = (rollout or default_rollout())(scene, point, settings)
    return trace_from_joint_positions(
        settings.chain.build(), point, result.times, result.joint_positions,
        candidate_id=int(optimal["candidate_id"]), index=tuple(int(v) for v in optimal["index"]),
        outcome=result.outcome.label,
    )
