"""``python -m incision_planner.cli``: the offline plan, :mod:`incision_planner.apps.plan`."""
from .apps.plan import main

if __name__ == "__main__":
    raise SystemExit(main())
