"""The DDS domains of the test runs' graphs, reserved by lock files so that concurrent runs never share one
(re-exported by graph_helpers; a module of its own because it starts nothing)."""

from __future__ import annotations

import os
import tempfile

# DDS domains the graphs of concurrent test runs may use (Fast DDS on Linux: 0-101 keep their ports below the
# ephemeral range; 102-120 have served here too). A domain is reserved by an exclusive lock on a file of its own,
# so two test runs on one machine (or a test run and `make graph`'s 42) never share one.
_DOMAIN_RANGE = [d for d in range(1, 121) if d != 42]
_HELD_PER_RUN = 40  # a run reuses its own domain only after 40 newer graphs (no graph lives that long)
_LOCK_DIR = os.path.join(tempfile.gettempdir(), "incision_planner_test_domains")
_held: list[tuple[int, int]] = []  # (domain, locked file descriptor), oldest first
_permanent: list[tuple[int, int]] = []  # held until the run ends (reserved_domain)


def reserved_domain() -> int:
    """A DDS domain this test run holds until it ends (for a module's constant domain, taken at import): like
    :func:`private_domain`, never released to newer graphs."""
    domain = private_domain()
    _permanent.append(_held.pop())
    return domain


def private_domain() -> int:
    """A DDS domain for one graph of this test run that no other process holding such a lock uses: the next
    free one after the run's own ROS_DOMAIN_ID (set per run by scripts/ros_env.sh), locked until this run has
    taken ``_HELD_PER_RUN`` newer ones (or ends). Raises RuntimeError when every domain is held."""
    import fcntl

    os.makedirs(_LOCK_DIR, exist_ok=True)
    start = int(os.environ.get("ROS_DOMAIN_ID", os.getpid() % 100 + 1))
    recent = {d for d, _fd in _held + _permanent}
    order = sorted(_DOMAIN_RANGE, key=lambda d: ((d - start - 1) % 121, d))
    for domain in order:
        if domain in recent:
            continue
        fd = os.open(os.path.join(_LOCK_DIR, f"{domain}.lock"), os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        _held.append((domain, fd))
        if len(_held) > _HELD_PER_RUN:
            os.close(_held.pop(0)[1])  # the oldest: released (its lock with its file) after the new one is taken
        return domain
    raise RuntimeError(f"no free DDS domain in 1-120: every one is held by a test run ({_LOCK_DIR})")
