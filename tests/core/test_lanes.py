"""The lane kernel (core/kernels/lanes.py) against the scalar kernel ``eval_step``, which is the reference path.

States come from real rollouts of four candidates of the built-in scene (the scalar kernel stepped by the
rollout's semi-implicit Euler, checked against ``fast.fast_rollout``'s own recorded joints); every expected value
is the scalar kernel's output on the same state with the same warm-start history.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from incision_planner.core import fast, fast_probes
from incision_planner.core import kernels as fk
from incision_planner.core.kernels.lanes import LANES, eval_step_lanes
from incision_planner.core.kernels.workspace import make_lane_workspace, reset_workspace
from incision_planner.core.scene import builtin_scene

RTOL = 1e-10
ERROR_FLOOR = 1e-3  # m or rad: the errors' scale below which 1e-10 relative is finer than their own rounding
STEPS = 90  # rollout steps recorded per candidate
WINDOW = 50  # consecutive steps the lanes are compared over (the warm starts carried through)
STARTS = (0, 13, 27, 40)  # each lane's first step: the lanes sit at different phases of the path


@dataclass
class Recorded:
    """One candidate's rollout: its point, Z0 and the states (q, qd) at steps 0..STEPS-1."""

    p_c: np.ndarray
    Z0: np.ndarray
    q: np.ndarray  # (STEPS, nj)
    qd: np.ndarray  # (STEPS, nj)


@pytest.fixture(scope="module")
def setup():
    scene = builtin_scene()
    settings = replace(scene.settings, steps=STEPS, record_every=1)
    arrays, table, gains, states = fast_probes.scalar_states(scene, settings, LANES, STEPS)
    return scene, settings, states, arrays, table, gains


def _scalar(arrays, gains, table, phi, q, qd, p_c, Z0, W):
    out = np.zeros(q.shape[0])
    errors = fk.eval_step(q, qd, table, phi, p_c, Z0, gains, arrays.jR, arrays.jt, arrays.jax, arrays.jtype,
                          arrays.n, arrays.m, arrays.frame_R, arrays.frame_t, W, out)
    return out, np.array(errors), W[33][-3:].copy()


@pytest.fixture(scope="module")
def recorded(setup) -> list[Recorded]:
    """Four candidates far apart on the grid that pass reachability and IK, each stepped STEPS steps by the
    scalar kernel (fast_probes.scalar_states)."""
    states = setup[2]
    assert len(states) == LANES
    return [Recorded(p_c=p_c, Z0=Z0, q=qs, qd=qds) for p_c, Z0, qs, qds in states]


def test_states_are_the_rollouts(setup, recorded) -> None:
    """The recorded states are those of the engine's own rollout (fast_rollout's recorded joints)."""
    scene, settings, *_ = setup
    for rec in recorded:
        result = fast.fast_rollout(scene, rec.p_c, settings)
        assert result.steps_done == STEPS
        np.testing.assert_allclose(result.joint_positions, rec.q, rtol=0, atol=1e-9)
        assert np.max(np.abs(rec.qd[-1])) > 0.0  # the joints move: the states are not all the same


def _lane_inputs(recorded, lanes, starts, k, table):
    """The lane arrays at window step k: lane l holds candidate lanes[l] at step starts[l] + k."""
    q = np.ascontiguousarray(np.stack([recorded[c].q[s + k] for c, s in zip(lanes, starts, strict=True)], axis=1))
    qd = np.ascontiguousarray(np.stack([recorded[c].qd[s + k] for c, s in zip(lanes, starts, strict=True)], axis=1))
    des = np.ascontiguousarray(table[[s + k for s in starts]].T)
    return q, qd, des


def _run_lanes(setup, recorded, lanes, starts, poisoned: int | None = None):
    """eval_step_lanes over WINDOW consecutive steps from a fresh lane workspace: (qddot, errors, axis) per step
    (lane ``poisoned``, if given, gets NaN joint positions from the window's middle on)."""
    _, _, _, arrays, table, gains = setup
    W = make_lane_workspace(arrays.n, arrays.m)
    reset_workspace(W, make_lane_workspace(arrays.n, arrays.m))
    p_c = np.ascontiguousarray(np.stack([recorded[c].p_c for c in lanes], axis=1))
    Z0 = np.ascontiguousarray(np.stack([recorded[c].Z0 for c in lanes], axis=2))
    nj = arrays.n + arrays.m
    qdd, err, axis = np.zeros((WINDOW, nj, LANES)), np.zeros((WINDOW, 3, LANES)), np.zeros((WINDOW, 3, LANES))
    for k in range(WINDOW):
        q, qd, des = _lane_inputs(recorded, lanes, starts, k, table)
        if poisoned is not None and k >= WINDOW // 2:
            q[:, poisoned] = np.nan
        eval_step_lanes(q, qd, des, p_c, Z0, gains, arrays.jR, arrays.jt, arrays.jax, arrays.jtype, arrays.n,
                        arrays.frame_R, arrays.frame_t, W, qdd[k], err[k], axis[k])
    return qdd, err, axis


def _run_scalar(setup, rec, start):
    """The scalar kernel over the same WINDOW steps of one candidate, from a fresh workspace (the same warm
    start as a lane)."""
    _, _, _, arrays, table, gains = setup
    W = fk.make_workspace(arrays.n, arrays.m)
    outs = [_scalar(arrays, gains, table, start + k, rec.q[start + k], rec.qd[start + k], rec.p_c, rec.Z0, W)
            for k in range(WINDOW)]
    return tuple(np.stack(x) for x in zip(*outs, strict=True))


def _assert_close(actual: np.ndarray, expected: np.ndarray, what: str, floor: float = 0.0) -> None:
    """Relative agreement per step: the largest difference over the vector's largest entry (at least ``floor``:
    an error of 1e-13 m is a difference of positions ~1 m, whose rounding alone is ~1e-16 m)."""
    scale = np.maximum(np.max(np.abs(expected), axis=-1), floor)
    assert np.all(scale > 0.0), what
    rel = np.max(np.abs(actual - expected), axis=-1) / scale
    assert np.max(rel) <= RTOL, f"{what}: {np.max(rel):.3g} relative at step {int(np.argmax(rel))}"


def test_lanes_match_the_scalar_kernel(setup, recorded) -> None:
    lanes = tuple(range(LANES))
    qdd, err, axis = _run_lanes(setup, recorded, lanes, STARTS)
    for lane, (c, start) in enumerate(zip(lanes, STARTS, strict=True)):
        s_qdd, s_err, s_axis = _run_scalar(setup, recorded[c], start)
        _assert_close(qdd[:, :, lane], s_qdd, f"lane {lane} qddot")
        _assert_close(axis[:, :, lane], s_axis, f"lane {lane} shaft axis")
        for i, name in enumerate(("RCM error", "tip error", "orientation error")):
            _assert_close(err[:, i, lane][:, None], s_err[:, i][:, None], f"lane {lane} {name}", ERROR_FLOOR)


@pytest.fixture(scope="module")
def copied(setup, recorded):
    lanes = (0, 1, 2, 0)
    starts = (STARTS[0], STARTS[1], STARTS[2], STARTS[0])
    return _run_lanes(setup, recorded, lanes, starts)


def test_a_copied_lane_is_bit_identical(copied, setup, recorded) -> None:
    """Lane 3 holds lane 0's candidate at lane 0's steps: every output equals lane 0's bit for bit."""
    qdd, err, axis = copied
    for x in (qdd, err, axis):
        assert np.array_equal(x[..., 3], x[..., 0])
    s_qdd, _, _ = _run_scalar(setup, recorded[0], STARTS[0])
    _assert_close(qdd[:, :, 3], s_qdd, "copied lane qddot")


def test_a_non_finite_lane_leaves_the_others_alone(setup, recorded) -> None:
    """A lane whose state turns NaN (a diverged candidate, before it is masked) gives NaN qddot, and the other
    lanes' outputs are bit for bit those of the run without it (the Jacobi's extra sweeps are identities there)."""
    lanes = tuple(range(LANES))
    clean = _run_lanes(setup, recorded, lanes, STARTS)
    poisoned = _run_lanes(setup, recorded, lanes, STARTS, poisoned=LANES - 1)
    half = WINDOW // 2
    assert np.all(np.isnan(poisoned[0][half:, :, LANES - 1]))
    for x, y in zip(clean, poisoned, strict=True):
        assert np.array_equal(x[..., : LANES - 1], y[..., : LANES - 1])
        assert np.array_equal(x[:half], y[:half])
