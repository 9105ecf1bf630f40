"""The decision's numerical precision in dt (issue 25): the paper grid's best 5 at dt = 0.002, 0.001 and 0.0005 s
(the same 10 s path: N, 2N, 4N steps), fast engine.

* The error is first order: successive differences of F halve (their ratio is 2 for an O(dt) error), so the
  first-order Richardson limit ``F_lim = F(dt/4) + (F(dt/4) - F(dt/2))`` estimates F's dt -> 0 limit.
* The decision at the paper's dt is the limit's: the same optimum and the same order of the five.
* F at dt = 0.002 s lies within 2e-3 (relative) of that limit. The issue's 2e-4 is NOT met (xfail below): the
  error is the semi-implicit Euler integration's own, in the redundant chain's configuration (kappa and the
  repulsion depend on it), not where the sets are sampled (sampling steps 1..N instead of 0..N-1 moves F_kappa
  by ~5e-6 relative); a second-order integration needs two model evaluations per step (doc/design.md, Engines).
  ``--check-convergence`` says, per plan, whether a decision depends on it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from incision_planner.core import fast
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import plan_scene, record_from_rollout
from incision_planner.core.studies.convergence import best_feasible

pytestmark = pytest.mark.slow
DIVISORS = (1, 2, 4)  # dt = 0.002, 0.001, 0.0005 s


@pytest.fixture(scope="module")
def f_by_dt() -> tuple[list[int], np.ndarray]:
    """The best 5 candidate ids of the paper grid (best first at dt) and their F (5, 3) at dt / 1, 2, 4."""
    scene = builtin_scene()
    plan = plan_scene(scene, rollout=fast.fast_rollout, processes=1)
    ids = best_feasible(plan, 5)
    base = scene.settings
    table = np.zeros((len(ids), len(DIVISORS)))
    for row, cid in enumerate(ids):
        for col, div in enumerate(DIVISORS):
            settings = replace(base, dt=base.dt / div, steps=base.steps * div, record_every=base.record_every * div)
            result = fast.fast_rollout(scene, scene.candidates.points[cid], settings)
            record = record_from_rollout(cid, scene.candidates.indices[cid], result, scene.weights)
            assert record.cost is not None, f"candidate {cid} infeasible at dt / {div}"
            table[row, col] = record.cost.f
    return ids, table


def _limit(table: np.ndarray) -> np.ndarray:
    return table[:, 2] + (table[:, 2] - table[:, 1])


def test_the_error_is_first_order_in_dt(f_by_dt) -> None:
    _, table = f_by_dt
    ratio = (table[:, 1] - table[:, 0]) / (table[:, 2] - table[:, 1])
    assert np.all((ratio > 1.8) & (ratio < 2.2)), ratio


def test_the_decision_at_the_paper_dt_is_the_limit_s(f_by_dt) -> None:
    ids, table = f_by_dt
    limit = _limit(table)
    assert [ids[i] for i in np.argsort(table[:, 0], kind="stable")] == ids
    assert [ids[i] for i in np.argsort(limit, kind="stable")] == ids


def test_f_at_the_paper_dt_is_within_2e_3_of_its_limit(f_by_dt) -> None:
    _, table = f_by_dt
    limit = _limit(table)
    assert np.all(np.abs(table[:, 0] - limit) / limit < 2e-3)


@pytest.mark.xfail(strict=True, reason="first-order integration: F at dt = 0.002 s is up to ~1e-3 from its limit "
                   "(see the module's text); a second-order scheme doubles the model evaluations per step")
def test_f_at_the_paper_dt_is_within_2e_4_of_its_limit(f_by_dt) -> None:
    _, table = f_by_dt
    limit = _limit(table)
    assert np.all(np.abs(table[:, 0] - limit) / limit < 2e-4)
