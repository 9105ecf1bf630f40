"""README.md names nothing that does not exist: its repository paths, make targets and executables.

Paths are the words of its code (inline and fenced) that start with a top-level entry of the repository, a
directory of the package (core/, ros/, doc/, ...) or an interface package; the executables are those of its
`<exe>` list and of `ros2 run incision_planner <exe>` lines, checked against setup.py's console_scripts.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "ros_ws" / "src"
PACKAGE = SRC / "incision_planner"
README = (REPO / "README.md").read_text()
#: written by the build or by a run, not part of the repository
GENERATED = ("ros_ws/install", "ros_ws/build", "ros_ws/log", "out/", ".venv")


def code_text(markdown: str) -> str:
    """The fenced blocks and the inline code of ``markdown``, one after the other."""
    fenced = re.findall(r"^```[^\n]*\n(.*?)^```", markdown, re.MULTILINE | re.DOTALL)
    prose = re.sub(r"^```[^\n]*\n.*?^```", "", markdown, flags=re.MULTILINE | re.DOTALL)
    return "\n".join([*fenced, *re.findall(r"`([^`\n]+)`", prose)])


def roots() -> dict[str, Path]:
    """First path component -> the directory it is relative to."""
    found = {p.name: REPO for p in REPO.iterdir() if not p.name.startswith(".") and p.name != "out"}
    found |= {p.name: PACKAGE for p in PACKAGE.iterdir() if p.is_dir()}
    found |= {p.name: PACKAGE / "incision_planner" for p in (PACKAGE / "incision_planner").iterdir() if p.is_dir()}
    found |= {p.name: SRC for p in SRC.iterdir() if p.is_dir()}
    return found


def graph_names() -> set[str]:
    """The graph's topic, service and action names as the README writes them (relative: ``incision_planner/scores``
    is a topic, not the package directory)."""
    from incision_planner.ros import topics

    names = {row.name for row in topics.TOPICS} | {topics.SERVICE, topics.ACTION, topics.RECORD_SERVICE}
    return {name.lstrip("/") for name in names}


def named_paths() -> set[str]:
    bases, names = roots(), graph_names()
    paths = set()
    for word in re.split(r"[\s=\"'(),;]+", code_text(README)):
        word = word.rstrip(".:")
        if "/" in word and word.split("/")[0] in bases and not re.search(r"[<>{}*$]|\.\.\.", word) \
                and not word.startswith(GENERATED) and word not in names:
            paths.add(word)
    return paths


def exists(path: str) -> bool:
    base = roots()[path.split("/")[0]] / path
    # an interface is named without its extension (incision_msgs_py/srv/PlanIncision)
    return base.exists() or any(base.parent.glob(f"{base.name}.*"))


def console_scripts() -> set[str]:
    setup = (PACKAGE / "setup.py").read_text()
    return set(re.findall(r'"([\w-]+) = incision_planner\.[\w.]+:main"', setup))


def test_every_repository_path_the_readme_names_exists() -> None:
    paths = named_paths()
    assert len(paths) > 20  # the extraction finds them (scripts/, tests/, core/, ...)
    assert [p for p in sorted(paths) if not exists(p)] == []


def test_every_make_target_the_readme_names_exists() -> None:
    targets = set(re.findall(r"^([\w-]+):", (REPO / "Makefile").read_text(), re.MULTILINE))
    named = set(re.findall(r"\bmake ([a-z][\w-]*)", code_text(README)))
    assert {"demo", "test", "setup"} <= named
    assert named - targets == set()


def test_the_readme_lists_every_executable_and_only_those() -> None:
    (listed,) = re.findall(r"with `<exe>` one of (.*?)\.", README, re.DOTALL)
    names = set(re.findall(r"`([\w-]+)`", listed))
    scripts = console_scripts()
    assert names == {s for s in scripts if "-" not in s}  # the hyphenated ones are the 0.1 aliases
    assert {s.replace("-", "_") for s in scripts} == names  # every alias names a snake_case executable
    run = set(re.findall(r"ros2 run incision_planner ([\w-]+)", README))
    assert run and run <= names


def test_the_readme_opens_with_what_it_is_and_the_two_commands() -> None:
    title, first = README.split("\n\n")[:2]
    assert title == "# Incision planner"
    assert "`make demo`" in first and "`make test`" in first and "ROS 2" in first
