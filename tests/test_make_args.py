"""The Makefile's PLAN_ARGS, CLIENT_ARGS and SCENE_BUILD_ARGS reach their programs word for word: a `;` (the
README's ``--bases=0.02,0,0;0,-0.03,0.01``) or a quoted path with a space is the program's, never the shell's.

``make -o setup`` runs a recipe without the set-up; the program it runs is a stand-in that prints its arguments.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.graph  # runs make and scripts/run_args.py

REPO = Path(__file__).resolve().parents[1]
BASES = "--bases=0.02,0,0;0,-0.03,0.01"


def make(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["make", "--no-print-directory", "-o", "setup", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=60, env={**os.environ, **(env or {})}, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("value, words", [
    (BASES, [BASES]),
    (f"--json 'out/a plan.json' {BASES} --grid 0.004", ["--json", "out/a plan.json", BASES, "--grid", "0.004"]),
    ("", []),
])
def test_make_plan_passes_plan_args_word_for_word(tmp_path: Path, value: str, words: list[str]) -> None:
    fake = tmp_path / "python"  # the recipe's `python`, found first on PATH
    fake.write_text(f"#!/bin/sh\nexec {sys.executable} -c 'import json, sys; print(json.dumps(sys.argv[1:]))' "
                    '"$@"\n')
    fake.chmod(0o755)
    (tmp_path / "python3").symlink_to(sys.executable)  # run_args.py's interpreter (not a shim that edits PATH)
    done = make("plan", f"PLAN_ARGS={value}", f"RUN=env PATH={tmp_path}:{os.environ['PATH']}")
    assert done.returncode == 0, done.stderr
    assert "command not found" not in done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == ["-m", "incision_planner.cli", *words]


@pytest.mark.parametrize("target, variable, program", [
    ("plan-client", "CLIENT_ARGS", "ros_ws/install/incision_planner/lib/incision_planner/plan_client"),
    ("scene-build", "SCENE_BUILD_ARGS", "python"),
])
def test_the_other_recipes_hand_their_args_to_run_args_as_one_word(target: str, variable: str,
                                                                   program: str) -> None:
    value = f"{BASES} --out 'a b' it\\'s"
    done = make("-n", target, f"{variable}={value}")
    assert done.returncode == 0, done.stderr
    words = shlex.split(done.stdout.strip().splitlines()[-1])  # as the recipe's shell splits the line
    at = words.index("scripts/run_args.py")
    assert words[at + 1] == value and words[at + 2] == program


def test_run_args_splits_as_the_shell_does_but_runs_no_shell() -> None:
    done = subprocess.run([str(REPO / "scripts" / "run_args.py"), "a;b 'c d' \"e f\" $HOME | g",
                           "python3", "-c", "import json, sys; print(json.dumps(sys.argv[1:]))"],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == ["a;b", "c d", "e f", "$HOME", "|", "g"]
