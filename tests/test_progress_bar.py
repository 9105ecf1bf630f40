"""The apps' progress on stderr: a tqdm bar on a terminal (a pseudo-terminal here), never in a pipe or a log,
where a plan, a study or a scene build writes a few summary lines instead of one per candidate.
"""

from __future__ import annotations

import fcntl
import os
import pty
import re
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest

pytestmark = pytest.mark.graph  # runs the apps as subprocesses

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "ros_ws/src/incision_planner/incision_planner/core/data/clinical_example"
#: a short offline plan of the built-in scene's 60 candidates, and a study of 2 draws of 2 candidates
PLAN = ["-m", "incision_planner.cli", "--steps", "100", "--processes", "1", "--engine", "fast"]
STUDY = ["--uncertainty", "2", "--reg-rot-deg", "1", "--study-candidates", "2"]
SCENE_BUILD = ["-m", "incision_planner.apps.scene_build", "build", "--no-bag", "--tumour", f"{EXAMPLE}/labels.nii.gz:3",
               "--forbidden", f"liver={EXAMPLE}/labels.nii.gz:1", "--organ", f"{EXAMPLE}/labels.nii.gz:2",
               "--registration", f"{EXAMPLE}/registration.tfm", "--path-markups", f"{EXAMPLE}/path.mrk.json",
               "--candidates-markups", f"{EXAMPLE}/ports.mrk.json"]
BAR = re.compile(r"\d+%\|.*\| *(\d+)/(\d+) \[")  # tqdm's "rollouts:  50%|#####     | 30/60 [00:01<00:01, ...]"


def run_piped(args: list[str]) -> str:
    """The app's stderr when it is a pipe (as under a log collector)."""
    done = subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=600,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr
    return done.stderr


def run_on_terminal(args: list[str]) -> str:
    """The app's stderr when it is a terminal (a pseudo-terminal; stdout stays a pipe)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # 24 x 120, as a terminal window
    popen = subprocess.Popen([sys.executable, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=slave,
                             stdin=subprocess.DEVNULL)
    os.close(slave)
    chunks = []
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # EIO: the terminal's last writer is gone
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(master)
    assert popen.wait(timeout=600) == 0
    assert popen.stdout is not None
    popen.stdout.close()
    return b"".join(chunks).decode(errors="replace")


def test_a_piped_plan_and_study_write_a_few_progress_lines_and_no_bar() -> None:
    stderr = run_piped([*PLAN, *STUDY])
    assert "\r" not in stderr and not BAR.search(stderr), stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("rollouts: ")]
    assert 2 <= len(lines) <= 8, stderr  # at most 4 a run (the plan, the study), not one per candidate
    assert "rollouts: 60/60 (100 %)" in stderr


def test_a_plan_on_a_terminal_draws_a_bar() -> None:
    stderr = run_on_terminal(PLAN)
    bars = BAR.findall(stderr)
    assert bars and bars[-1] == ("60", "60"), stderr[-2000:]
    assert "\r" in stderr  # redrawn in place
    assert not [ln for ln in stderr.splitlines() if ln.startswith("rollouts: 6")]  # no summary lines there


def test_the_scene_build_bar_is_on_a_terminal_only(tmp_path: Path) -> None:
    piped = run_piped([*SCENE_BUILD, "--out", str(tmp_path / "piped")])
    assert "\r" not in piped and not BAR.search(piped)
    assert len([ln for ln in piped.splitlines() if ln.startswith("scene build: ")]) == 1, piped
    on_terminal = run_on_terminal([*SCENE_BUILD, "--out", str(tmp_path / "tty")])
    bars = BAR.findall(on_terminal)
    assert bars and bars[-1][0] == bars[-1][1], on_terminal[-2000:]
