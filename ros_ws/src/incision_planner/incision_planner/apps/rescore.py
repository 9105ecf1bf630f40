"""``rescore``: re-score a recorded plan with other weights, offline, from the metric sets in its bag.

    rescore BAG [--weight w_x=5 ...] [--json PATH] [--plan-id ID]

The bag's ``RolloutResult`` messages carry every candidate's full-rate per-step sets (one per row of the metric
table), so eqs 22-26 are evaluated again with the new weights; nothing is simulated.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from ..bag.errors import BagError
from ..bag.reader import bag_info, read_messages
from ..core.metrics import CostWeights, parse_weight_overrides
from ..core.model import CandidateRecord
from ..core.plan_document import plan_document
from ..core.scene import settings_to_json
from ..core.search import rank
from ..ros import topics
from ..ros.messages import point_array, record_from_result_msg, result_problem, settings_from_msg, weights_from_msg
from .plan import format_summary, format_table


def rescore_bag(path: str | os.PathLike[str], weights: CostWeights | None = None,
                plan_id: str | None = None) -> dict[str, Any]:
    """The recorded plan scored with ``weights`` (default: the weights the plan ran with), in the plan.json schema.

    Raises
    ------
    ValueError
        If the bag holds no plan scene, or no result for the plan.
    """
    scene = None
    results: dict[int, list[Any]] = {}
    # the plan scene and the results, whatever namespace the bag was recorded in (``/or2/incision_planner/...``)
    names = {t.name: topics.relative_of(t.name) for t in bag_info(path).topics}
    wanted = [name for name, relative in names.items() if relative in (topics.PLAN_SCENE, topics.RESULTS)]
    for topic, msg, _ in read_messages(path, wanted):
        if names[topic] == topics.PLAN_SCENE and scene is None and (plan_id is None or msg.plan_id == plan_id):
            scene = msg
        elif names[topic] == topics.RESULTS and scene is not None and msg.plan_id == scene.plan_id:
            results.setdefault(msg.candidate_id, []).append(msg)
    if scene is None:
        raise ValueError(f"bag {path}: no {topics.PLAN_SCENE} message{f' for plan {plan_id}' if plan_id else ''}")
    steps = int(scene.settings.steps)
    planned_with = weights_from_msg(scene.weights, "plan_scene.weights")
    weights = weights or planned_with
    records: list[CandidateRecord] = []
    for candidate_id in sorted(results):
        expected = point_array(scene.candidates[candidate_id]) if candidate_id < len(scene.candidates) else None
        # the first valid result wins, as in the scorer (a malformed one before it was rejected and re-run)
        valid = [m for m in results[candidate_id] if not result_problem(m, steps, expected)]
        if valid:
            records.append(record_from_result_msg(valid[0], weights))
    if not records:
        raise ValueError(f"bag {path}: no usable rollout result for plan {scene.plan_id}")
    best = rank(records)
    settings = settings_from_msg(scene.settings, "plan_scene.settings")
    return plan_document(records, best, settings_to_json(settings, planned_with), 0.0, plan_id=scene.plan_id,
                         complete=len(records) == scene.candidate_count, weights=weights.as_dict())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rescore", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", type=Path)
    parser.add_argument("--weight", action="append", default=[], help="weight override, e.g. w_x=5")
    parser.add_argument("--plan-id", help="which plan of the bag (default: the first)")
    parser.add_argument("--json", type=Path, help="write the re-scored plan here")
    args = parser.parse_args(argv)
    try:
        base = rescore_bag(args.bag, plan_id=args.plan_id)
        weights = parse_weight_overrides(args.weight, CostWeights(**base["weights"]))
        plan = rescore_bag(args.bag, weights, plan_id=args.plan_id)
    except (BagError, ValueError, OSError) as error:  # a cut bag: BagError naming the bag and its repair
        print(f"rescore: {error}", file=sys.stderr)
        return 2
    print(format_table(plan))
    print(format_summary({**plan, "wall_time_s": 0.0}).rsplit("\n", 1)[0])
    print(f"weights: {plan['weights']}")
    if args.json:
        args.json.write_text(json.dumps(plan, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
