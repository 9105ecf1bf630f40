"""Run `make demo` N times in a row and count the passes (not part of `make test`: a warm-run soak of the demo).

    python3 scripts/demo_repeat.py [-n 20] [--log-dir out/demo_runs] [--stop-on-failure]

A run passes when `make demo` exits 0, its plan.json says success, and the bag it printed is
`out/demo/bag/plan_<...>` and closed complete. Each run's output goes to LOG_DIR/run_<k>.log; the last line
printed is the count, e.g. `demo: 20/20 runs passed`.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BAG_LINE = re.compile(r"^bag (out/demo/bag/plan_[0-9_]+): ", re.MULTILINE)


def one_run(log: Path) -> tuple[bool, str]:
    """One `make demo`: (passed, why not / the bag)."""
    with log.open("w") as out:
        code = subprocess.run(["make", "demo"], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT).returncode
    text = log.read_text(errors="replace")
    plan_file = ROOT / "out" / "demo" / "plan.json"
    plan = json.loads(plan_file.read_text()) if plan_file.exists() else {}
    bag = BAG_LINE.search(text)
    if code != 0:
        return False, f"exit status {code}"
    if not plan.get("success"):
        return False, f"plan failed: {plan.get('message', 'no plan.json')}"
    if bag is None:
        return False, "no bag path of the form out/demo/bag/plan_<...> printed"
    if not plan.get("bag_complete"):
        return False, f"bag {bag.group(1)} not complete"
    return True, bag.group(1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-n", "--runs", type=int, default=20)
    parser.add_argument("--log-dir", type=Path, default=ROOT / "out" / "demo_runs")
    parser.add_argument("--stop-on-failure", action="store_true")
    args = parser.parse_args()
    args.log_dir.mkdir(parents=True, exist_ok=True)
    passed = 0
    for k in range(1, args.runs + 1):
        started = time.monotonic()
        ok, detail = one_run(args.log_dir / f"run_{k}.log")
        passed += ok
        print(f"run {k}/{args.runs}: {'pass' if ok else 'FAIL'} ({detail}; {time.monotonic() - started:.0f} s)",
              flush=True)
        if not ok and args.stop_on_failure:
            break
    print(f"demo: {passed}/{args.runs} runs passed")
    return 0 if passed == args.runs else 1


if __name__ == "__main__":
    sys.exit(main())
