"""One numba cache for the fast engine's kernels, keyed on the whole kernels folder (core/kernels/cache.py).

* The key: two copies of the folder at different paths have the same digest; an edit of any one file (a callee
  in another module than its callers) changes it.
* The real thing (slow: one cold compile): the kernels of a copy of the package at another path, compiled into
  an empty cache, are what a fresh process of the source tree then loads, every kernel from that cache (numba's
  own counters: no cache miss), as the installed package and the source tree do after `make setup`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from incision_planner.core.kernels import cache

PACKAGE = Path(cache.__file__).resolve().parents[2]  # .../incision_planner (the package directory)

# Runs in a fresh process: the first rollout, then numba's cache counters of every kernel of the folder.
FIRST_ROLLOUT = """
import json, sys
from incision_planner.core import fast, kernels
from incision_planner.core.kernels import cache
from numba.core.registry import CPUDispatcher
fast.warm_up()
stats = {}
for module in list(sys.modules.values()):
    if getattr(module, "__name__", "").startswith("incision_planner.core.kernels."):
        for name, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.__module__ == module.__name__ and value.signatures:
                stats[module.__name__ + "." + name] = [sum(value.stats.cache_hits.values()),
                                                       sum(value.stats.cache_misses.values())]
# the rollouts specialised for each shape (closures of rollout_for, not module attributes; the warm-up ran them)
for n, m in sorted(kernels.SPECIALISED_SHAPES):
    specialised = kernels.rollout_for(n, m)
    stats[f"rollout_for({n}, {m})"] = [sum(specialised.stats.cache_hits.values()),
                                       sum(specialised.stats.cache_misses.values())]
from incision_planner.core.scene import builtin_scene
builtin = fast._chain_for(builtin_scene().settings.chain)[1]
print(json.dumps({"dir": str(cache.cache_dir()), "kernels": str(cache.KERNELS_DIR), "stats": stats,
                  "builtin": f"rollout_for({builtin.n}, {builtin.m})"}))
"""


def test_two_copies_of_the_folder_share_a_key_and_any_edit_changes_it(tmp_path: Path) -> None:
    copy = tmp_path / "elsewhere" / "kernels"
    shutil.copytree(cache.KERNELS_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert cache.folder_digest(copy) == cache.folder_digest(cache.KERNELS_DIR)
    callee = copy / "bvh.py"  # called by repulsion.py and, through it, rollout.py
    callee.write_text(callee.read_text() + "\n# an edit\n")
    assert cache.folder_digest(copy) != cache.folder_digest(cache.KERNELS_DIR)


def _first_rollout(python_path: Path, cache_root: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": f"{python_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "INCISION_PLANNER_KERNEL_CACHE": str(cache_root)}
    done = subprocess.run([sys.executable, "-c", FIRST_ROLLOUT], env=env, capture_output=True, text=True,
                          timeout=900, cwd=python_path)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.graph
@pytest.mark.slow
def test_a_copy_at_another_path_compiles_what_the_source_tree_then_loads(tmp_path: Path) -> None:
    other = tmp_path / "installed"
    shutil.copytree(PACKAGE, other / "incision_planner", ignore=shutil.ignore_patterns("__pycache__"))
    cache_root = tmp_path / "cache"
    compiled = _first_rollout(other, cache_root)
    assert Path(compiled["kernels"]) == (other / "incision_planner" / "core" / "kernels").resolve()
    assert sum(miss for _, miss in compiled["stats"].values()) > 0, "the empty cache gave the copy its kernels"
    loaded = _first_rollout(PACKAGE.parent, cache_root)
    assert Path(loaded["kernels"]) == cache.KERNELS_DIR
    assert loaded["dir"] == compiled["dir"]
    # the rollout kernel (specialised for the chain) comes from the cache with its callees linked in: only it
    # (and none compiled) is typed
    assert loaded["stats"][loaded["builtin"]][0] > 0
    missed = {name: counts for name, counts in loaded["stats"].items() if counts[1]}
    assert not missed, f"kernels the source tree compiled again (hits, misses): {missed}"
