"""The test runs' DDS domains: a domain another run holds (its lock file locked) is never handed out, a run's
recent domains are not reused, and the oldest is released after ``_HELD_PER_RUN`` newer ones."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

import dds_domains
import pytest


@pytest.fixture
def fresh_allocator(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(dds_domains, "_LOCK_DIR", str(tmp_path))
    monkeypatch.setattr(dds_domains, "_held", [])
    monkeypatch.setattr(dds_domains, "_permanent", [])
    monkeypatch.setenv("ROS_DOMAIN_ID", "10")
    return tmp_path


def hold_as_another_run(lock_dir: Path, domain: int) -> int:
    fd = os.open(lock_dir / f"{domain}.lock", os.O_CREAT | os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a separate open file: flock conflicts as across processes
    return fd


def test_domains_another_run_holds_are_skipped(fresh_allocator: Path) -> None:
    others = [hold_as_another_run(fresh_allocator, d) for d in (11, 12, 14)]
    try:
        got = [dds_domains.private_domain() for _ in range(3)]
        assert got == [13, 15, 16]  # after the run's own 10, in order, skipping 11, 12 and 14
        with pytest.raises(BlockingIOError):  # and this run now holds what it got
            hold_as_another_run(fresh_allocator, 13)
    finally:
        for fd in others:
            os.close(fd)


def test_recent_domains_are_not_reused_and_the_oldest_is_released(fresh_allocator: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dds_domains, "_HELD_PER_RUN", 3)
    monkeypatch.setattr(dds_domains, "_DOMAIN_RANGE", [1, 2, 3, 4, 5])
    first = [dds_domains.private_domain() for _ in range(3)]
    assert sorted(first) == [1, 2, 3]
    assert dds_domains.private_domain() == 4  # the fourth releases the oldest (1) ...
    os.close(hold_as_another_run(fresh_allocator, first[0]))  # ... which another run could take now
    reserved = dds_domains.reserved_domain()  # held to the end: never handed out again
    assert all(dds_domains.private_domain() != reserved for _ in range(6))


def test_every_domain_held_is_a_clear_error(fresh_allocator: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dds_domains, "_DOMAIN_RANGE", [5])
    fd = hold_as_another_run(fresh_allocator, 5)
    try:
        with pytest.raises(RuntimeError, match="no free DDS domain"):
            dds_domains.private_domain()
    finally:
        os.close(fd)
