"""The graph's health as diagnostic statuses, without ROS: what a node knows in, (level, name, message, values) out.

The planner reports itself and every worker as its heartbeats show it (a frozen worker cannot report itself),
each worker its engine and jobs, the scorer the plans it holds; ros/diagnostics.py publishes them on
``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["ERROR", "OK", "WARN", "Status", "planner_statuses", "scorer_status", "worker_status"]

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels
PREFIX = "incision_planner: "
#: free space of the recording root under this many times min_free_bytes (or 1 GiB when it is 0): WARN
DISK_WARN_FACTOR = 2.0


@dataclass(frozen=True)
class Status:
    """One diagnostic status: level (OK, WARN, ERROR), name, message and key/values, for ``hardware_id``."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: tuple[tuple[str, str], ...] = ()


def planner_statuses(node: str, running: int, queued: int, slots: int, recorder_alive: bool,
                     free_bytes: int | None, min_free_bytes: int, heartbeats: Mapping[str, float],
                     worker_timeout_s: float) -> list[Status]:
    """The planner's status and one per worker it has heard of.

    running, queued : plans running and calls waiting for a slot (of ``slots``).   recorder_alive : its
    recorder process runs.   free_bytes : free space of the recording root's file system (None: unknown).
    heartbeats : worker -> age of its last heartbeat, s.   worker_timeout_s : silence after which a worker is gone.
    """
    level, problems = OK, []
    if not recorder_alive:
        level, problems = ERROR, ["the recorder is gone: plans cannot be recorded"]
    floor = min_free_bytes if min_free_bytes > 0 else 1 << 30
    if free_bytes is not None and free_bytes < floor * DISK_WARN_FACTOR:
        full = min_free_bytes > 0 and free_bytes < min_free_bytes
        level = max(level, ERROR if full else WARN)
        problems.append(f"disk nearly full: {free_bytes / 2**20:.0f} MiB free at the recording root "
                        f"(keeps {min_free_bytes / 2**20:.0f} MiB)")
    live = sum(1 for age in heartbeats.values() if age <= worker_timeout_s)
    if not live:
        level = max(level, WARN)
        problems.append("no live simulator worker")
    message = "; ".join(problems) or f"{running} plan(s) running, {queued} waiting, {live} worker(s)"
    values = (("plans running", str(running)), ("plans waiting", str(queued)), ("slots", str(slots)),
              ("recorder", "running" if recorder_alive else "gone"),
              ("free bytes at the recording root", "unknown" if free_bytes is None else str(free_bytes)),
              ("live workers", str(live)))
    statuses = [Status(level, PREFIX + "planner", message, node, values)]
    for worker, age in sorted(heartbeats.items()):
        if age <= worker_timeout_s:
            worker_level, text = OK, "heartbeats arriving"
        else:
            worker_level, text = ERROR, f"stalled or gone: no heartbeat for {age:.1f} s (> {worker_timeout_s:g} s)"
        statuses.append(Status(worker_level, f"{PREFIX}worker {worker} (as the planner sees it)", text, node,
                               (("heartbeat age s", f"{age:.2f}"),)))
    return statuses


def worker_status(node: str, engine: str, compile_state: str, jobs_done: int, last_job_age_s: float,
                  busy: bool, queued: int) -> Status:
    """A worker's own status (named after ``node``, its fully qualified name).
    compile_state : "compiling", "ready" or "unavailable" (the fast engine's).
    last_job_age_s : s since its last job ended (inf: none yet)."""
    level = WARN if compile_state == "unavailable" else OK
    message = ("fast engine unavailable: running the reference engine" if level == WARN
               else f"{engine} engine {compile_state}, {jobs_done} job(s) done")
    last = "never" if math.isinf(last_job_age_s) else f"{last_job_age_s:.1f}"
    return Status(level, PREFIX + node.lstrip("/"), message, node,
                  (("engine", engine), ("compile state", compile_state), ("jobs done", str(jobs_done)),
                   ("s since the last job", last), ("busy", str(busy).lower()), ("queued", str(queued))))


def scorer_status(node: str, plans: int, keep_plans: int) -> Status:
    """The scorer's status: ``plans`` held of at most ``keep_plans``."""
    return Status(OK, PREFIX + "scorer", f"{plans} plan(s) held", node,
                  (("plans held", str(plans)), ("keep_plans", str(keep_plans))))
