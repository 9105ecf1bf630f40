"""Start and stop the graph (planner, simulators, scorer) as separate processes, without ros2 launch.

On the pip install there is no ``ros2 launch``; the demo, the benchmark and the integration tests use this to
run the very executables ``ros2 run incision_planner <exe>`` would run (``install/incision_planner/lib/...``),
each in its own process, and to stop them cleanly (SIGINT, then SIGKILL after a grace period). A graph in a
namespace (``namespace="/or2"``: ``-r __ns:=/or2`` for each process) has every name of its own under it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO


def config_file(name: str) -> Path:
    """An installed parameter file of this package (``share/incision_planner/config/NAME``)."""
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("incision_planner")) / "config" / name


def executable(name: str) -> Path:
    """Path of an installed executable of this package (what ``ros2 run incision_planner NAME`` runs)."""
    from ament_index_python.packages import get_package_prefix

    path = Path(get_package_prefix("incision_planner")) / "lib" / "incision_planner" / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: build the workspace first (make setup)")
    return path


@dataclass
class Process:
    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path
    log: IO[bytes]

    def alive(self) -> bool:
        return self.popen.poll() is None


@dataclass
class LocalGraph:
    """planner + ``workers`` simulators + scorer, each a process; logs in ``log_dir``.

    Parameters
    ----------
    workers : number of simulator processes.   log_dir : where each process writes its output.
    planner_params, simulator_params, scorer_params : ``name:=value`` ROS parameter overrides.
    env : extra environment (e.g. a private ROS_DOMAIN_ID); the current environment is inherited.
    prefix : a command every process runs under (e.g. ``ip netns exec NS``: a graph spread over network
        namespaces, as over hosts).
    namespace : the ROS namespace of every process ("" = the root namespace), e.g. ``/or2``.
    params_file : a YAML parameter file every process reads after config/'s (its keys pick the nodes:
        ``/**/planner:``, ``/**:``), before the ``*_params`` overrides; "" = none.
    """

    workers: int = 2
    log_dir: Path = Path("out/logs")
    planner_params: Sequence[str] = ()
    simulator_params: Sequence[str] = ()
    scorer_params: Sequence[str] = ()
    env: dict[str, str] = field(default_factory=dict)
    prefix: Sequence[str] = ()
    namespace: str = ""
    params_file: str = ""
    processes: list[Process] = field(default_factory=list)

    def start_node(self, exe: str, node_name: str, params: Sequence[str]) -> Process:
        """One more process of the graph: executable ``exe`` as node ``node_name``, with ``params``."""
        return self._start(exe, node_name, params)

    def _start(self, exe: str, node_name: str, params: Sequence[str]) -> Process:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{node_name}.log"
        log = log_path.open("wb")
        # The same YAML files as the launch file of a full ROS install, then the caller's overrides.
        args = [*self.prefix, str(executable(exe)), "--ros-args", "-r", f"__node:={node_name}",
                *(["-r", f"__ns:={self.namespace}"] if self.namespace else []),
                "--params-file", str(config_file(f"{exe}.yaml")),
                *(["--params-file", self.params_file] if self.params_file else [])]
        for param in params:
            args += ["-p", param]
        env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "PYTHONUNBUFFERED": "1", **self.env}
        popen = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=env, stdin=subprocess.DEVNULL)
        process = Process(node_name, popen, log_path, log)
        self.processes.append(process)
        return process

    def start(self) -> LocalGraph:
        for k in range(self.workers):
            self._start("simulator", f"simulator_{k + 1}", self.simulator_params)
        self._start("scorer", "scorer", self.scorer_params)
        self._start("planner", "planner", self.planner_params)
        return self

    def start_worker(self, name: str) -> Process:
        return self._start("simulator", name, self.simulator_params)

    def process(self, name: str) -> Process:
        return next(p for p in self.processes if p.name == name)

    def check_alive(self) -> None:
        dead = [p for p in self.processes if not p.alive()]
        if dead:
            details = "; ".join(f"{p.name} exited {p.popen.returncode}: {p.log_path}" for p in dead)
            raise RuntimeError(f"graph process died: {details}")

    def stop(self, grace_s: float = 10.0) -> dict[str, int | None]:
        """SIGINT every process, SIGKILL what is left after ``grace_s``; returns the exit codes."""
        for p in self.processes:
            if p.alive():
                p.popen.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace_s
        for p in self.processes:
            try:
                p.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait()
            p.log.close()
        return {p.name: p.popen.returncode for p in self.processes}

    def __enter__(self) -> LocalGraph:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
