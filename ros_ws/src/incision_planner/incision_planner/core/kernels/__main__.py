"""``python -m incision_planner.core.kernels``: compile the fast engine's kernels into their cache, or load them
from it, saying which before it starts and how long it took after (what ``make setup`` runs)."""

from __future__ import annotations

import sys

from . import cache

#: the cold compile measured on 2 cores (doc/design.md, Engines)
COMPILE_S = "80-120"


def main() -> int:
    if cache.is_compiled():
        print(f"fast engine: loading the compiled kernels from {cache.cache_dir()}", flush=True)
    else:
        print(f"compiling the fast engine, about {COMPILE_S} s (once: later runs load it from "
              f"{cache.cache_dir()})", flush=True)
    from ..fast import warm_up  # the kernels compile (or load) here

    print(f"fast engine ready in {warm_up():.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
