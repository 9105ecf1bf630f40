"""docker/: both images stay in step with the Makefile's set-up (read and parsed here; no Docker engine needed).

* the pip image runs the Makefile's entry points (`make venv` / `make setup`, `make demo`) from the Makefile's
  set-up inputs, on the Python version the Makefile asks for;
* the ROS image installs what `rosdep install` resolves package.xml to (tests/rosdep_keys.py): apt packages,
  and the pip keys only in a --system-site-packages venv at the versions pinned in requirements/ (nothing else,
  nothing different, never a numpy over the system one), builds the workspace's packages with colcon and
  launches a launch file that exists and is installed;
* both keep DDS discovery on localhost.
"""

from __future__ import annotations

import fnmatch
import json
import re
import shlex
from pathlib import Path
from typing import NamedTuple

import pytest
from rosdep_keys import DISTRIBUTIONS, resolve_ubuntu

ROOT = Path(__file__).resolve().parent.parent
DOCKER = ROOT / "docker"
PIP_IMAGE = DOCKER / "Dockerfile"
ROS_IMAGE = DOCKER / "Dockerfile.ros"
RUNTIME = ROOT / "requirements" / "runtime.txt"  # what the images install
DEV = ROOT / "requirements" / "dev.txt"  # runtime.txt and the test and lint tools (`make setup`)
CONSTRAINTS = ROOT / "requirements" / "constraints.txt"

# Build tools the ROS image takes from the ROS distribution (apt) instead of PyPI, and the apt package.
FROM_APT = {"catkin-pkg": "python3-catkin-pkg", "colcon-common-extensions": "python3-colcon-common-extensions"}
# Test and lint tools: the ROS image is a runtime image, the suite runs in the pip image.
# lint and test tools
DEV_ONLY = {"pytest", "hypothesis", "ruff", "mypy", "types-pyyaml", "rosbags", "mcap-ros2-support", "jsonschema"}
VENV = "/opt/incision/venv"
# package.xml dependencies that ros:jazzy-ros-base ships (REP 2001 ros_core / ros_base).
IN_ROS_BASE = {"rclpy", "builtin_interfaces", "rosidl_default_runtime", "ament_cmake", "python3-pytest"}


class Instruction(NamedTuple):
    keyword: str
    args: str


def parse_dockerfile(path: Path) -> list[Instruction]:
    """Instructions of a Dockerfile: continuation lines joined, comments (also inside a continuation) dropped."""
    instructions: list[Instruction] = []
    pending = ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line, pending = pending + line, ""
        keyword, _, args = line.partition(" ")
        instructions.append(Instruction(keyword.upper(), args.strip()))
    assert not pending, f"{path.name}: dangling line continuation"
    return instructions


def only(instructions: list[Instruction], keyword: str) -> list[str]:
    return [i.args for i in instructions if i.keyword == keyword]


def shell_commands(run: str) -> list[list[str]]:
    """A RUN line split into its simple commands (at &&, ||, ;), each tokenised like the shell."""
    return [shlex.split(part) for part in re.split(r"&&|\|\||;", run) if part.strip()]


def exec_form(args: str) -> list[str]:
    value = json.loads(args)
    assert isinstance(value, list) and all(isinstance(v, str) for v in value), args
    return value


def env_of(instructions: list[Instruction]) -> dict[str, str]:
    """ENV key=value pairs (the modern form, several per instruction)."""
    env: dict[str, str] = {}
    for args in only(instructions, "ENV"):
        for token in shlex.split(args):
            key, sep, value = token.partition("=")
            assert sep, f"ENV {args!r}: use the key=value form"
            env[key] = value
    return env


def normalise(name: str) -> str:
    """PEP 503 name normalisation: case and runs of -_. do not matter."""
    return re.sub(r"[-_.]+", "-", name).lower()


PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)(?:\[[^\]]*\])?==([^\s;]+)$")


def parse_pins(path: Path) -> dict[str, str]:
    """{normalised name: version} of the ``name==version`` lines of a requirements/constraints file."""
    pins: dict[str, str] = {}
    for raw in path.read_text().splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line or line.startswith("-"):
            continue
        match = PIN.match(line)
        assert match, f"{path.name}: not an exact pin: {line!r}"
        pins[normalise(match.group(1))] = match.group(2)
    return pins


# pip options that take a value: their value is not a requirement.
PIP_VALUE_OPTIONS = {"-c", "--constraint", "-r", "--requirement", "-t", "--target", "-i", "--index-url",
                     "--extra-index-url", "--prefix", "--root", "-e", "--editable", "--python"}


class PipInstall(NamedTuple):
    pins: dict[str, str]
    unpinned: list[str]
    options: list[str]
    constraints: list[str]
    requirement_files: list[str]


def pip_installs(instructions: list[Instruction]) -> list[PipInstall]:
    """Every ``pip install`` (``pip``, ``pip3``, ``python3 -m pip``) in the RUN lines."""
    found = []
    for run in only(instructions, "RUN"):
        for tokens in shell_commands(run):
            names = [Path(t).name for t in tokens]
            if "install" not in tokens or not any(n in ("pip", "pip3") for n in names[: names.index("install")]):
                continue
            args = tokens[tokens.index("install") + 1:]
            pins: dict[str, str] = {}
            unpinned, options, constraints, files = [], [], [], []
            k = 0
            while k < len(args):
                token = args[k]
                if token in PIP_VALUE_OPTIONS:
                    value = args[k + 1]
                    (constraints if token in ("-c", "--constraint") else files if token in ("-r", "--requirement")
                     else options).append(value)
                    options.append(token)
                    k += 2
                    continue
                if token.startswith("-"):
                    options.append(token)
                elif match := PIN.match(token):
                    pins[normalise(match.group(1))] = match.group(2)
                else:
                    unpinned.append(token)
                k += 1
            found.append(PipInstall(pins, unpinned, options, constraints, files))
    return found


def apt_packages(instructions: list[Instruction]) -> set[str]:
    packages: set[str] = set()
    for run in only(instructions, "RUN"):
        for tokens in shell_commands(run):
            if tokens[:2] in (["apt-get", "install"], ["apt", "install"]):
                packages |= {t for t in tokens[2:] if not t.startswith("-")}
    return packages


def workspace_packages() -> dict[str, Path]:
    """{package name: directory} of ros_ws/src, from each package.xml's <name>."""
    found = {}
    for xml in sorted((ROOT / "ros_ws" / "src").glob("*/package.xml")):
        name = re.search(r"<name>\s*([^<\s]+)\s*</name>", xml.read_text())
        assert name, xml
        found[name.group(1)] = xml.parent
    return found


def makefile_variable(name: str) -> str:
    text = (ROOT / "Makefile").read_text().replace("\\\n", " ")
    match = re.search(rf"^{name}\s*[:?]?=\s*(.*)$", text, re.MULTILINE)
    assert match, f"Makefile: no {name}"
    return match.group(1).strip()


@pytest.fixture(scope="module")
def pip_image() -> list[Instruction]:
    return parse_dockerfile(PIP_IMAGE)


@pytest.fixture(scope="module")
def ros_image() -> list[Instruction]:
    return parse_dockerfile(ROS_IMAGE)


# ---- parsers on known input (so the checks below mean what they say) ----

def test_parsers_on_known_text(tmp_path: Path) -> None:
    dockerfile = tmp_path / "Dockerfile"
    dockerfile.write_text(
        "FROM x\n# comment\nENV A=1 \\\n    B=two\n"
        "RUN apt-get update && apt-get install -y --no-install-recommends \\\n"
        "    # inside\n    cmake g++ \\\n"
        "    && python3 -m pip install --break-system-packages -c c.txt Foo_Bar==1.2 \\\n"
        "       baz[x]==3 qux\nCMD [\"make\", \"demo\"]\n"
    )
    parsed = parse_dockerfile(dockerfile)
    assert [i.keyword for i in parsed] == ["FROM", "ENV", "RUN", "CMD"]
    assert env_of(parsed) == {"A": "1", "B": "two"}
    assert apt_packages(parsed) == {"cmake", "g++"}
    (install,) = pip_installs(parsed)
    assert install.pins == {"foo-bar": "1.2", "baz": "3"} and install.unpinned == ["qux"]
    assert install.constraints == ["c.txt"] and "--break-system-packages" in install.options
    assert exec_form(only(parsed, "CMD")[0]) == ["make", "demo"]
    requirements = tmp_path / "r.txt"
    requirements.write_text("-c constraints.txt\n# x\nros-jazzy-rclpy[fastrtps]==7.1.6\nPyYAML==6.0.4  # y\n")
    assert parse_pins(requirements) == {"ros-jazzy-rclpy": "7.1.6", "pyyaml": "6.0.4"}


# ---- the requirement files ----

def requirement_options(path: Path) -> list[list[str]]:
    """The option lines (-r FILE, -c FILE) of a requirements file, tokenised."""
    lines = [raw.split("#", 1)[0].strip() for raw in path.read_text().splitlines()]
    return [line.split() for line in lines if line.startswith("-")]


def test_runtime_and_dev_requirements_split_under_one_constraints_file() -> None:
    """runtime.txt: what the nodes need (no test or lint tool); dev.txt: runtime.txt and those tools; both
    constrained by constraints.txt, which pins each of them at the same version; requirements.txt (kept for one
    release) names dev.txt; `make setup` installs dev.txt, the images runtime.txt only."""
    runtime, dev, constraints = parse_pins(RUNTIME), parse_pins(DEV), parse_pins(CONSTRAINTS)
    assert ["-c", "constraints.txt"] in requirement_options(RUNTIME)
    assert ["-r", "runtime.txt"] in requirement_options(DEV) and ["-c", "constraints.txt"] in requirement_options(DEV)
    assert requirement_options(ROOT / "requirements" / "requirements.txt") == [["-r", "dev.txt"]]
    assert set(dev) == DEV_ONLY and not set(runtime) & DEV_ONLY
    assert runtime["tqdm"] == "4.70.1" and dev["jsonschema"] == "4.26.0"
    for name, version in {**runtime, **dev}.items():
        assert constraints.get(name) == version, f"{name}=={version}: constraints.txt has {constraints.get(name)}"
    for name, version in {"attrs": "26.1.0", "jsonschema-specifications": "2025.9.1", "referencing": "0.37.0",
                          "rpds-py": "2026.9.1"}.items():  # jsonschema's own requirements
        assert constraints.get(name) == version, name
    assert makefile_variable("REQUIREMENTS") == "requirements/dev.txt"
    assert 'requirements="${REQUIREMENTS:-requirements/dev.txt}"' in (ROOT / "scripts" / "setup_venv.sh").read_text()


def test_both_images_install_the_runtime_requirements_only(pip_image: list[Instruction],
                                                           ros_image: list[Instruction]) -> None:
    args = dict(a.split("=", 1) for a in only(pip_image, "ARG"))
    assert args.get("REQUIREMENTS") == "requirements/runtime.txt"
    runs = [tokens for run in only(pip_image, "RUN") for tokens in shell_commands(run)]
    assert ["make", "venv", "REQUIREMENTS=$REQUIREMENTS"] in runs  # the ARG, not the Makefile's dev.txt default
    ros_copies = [source for args in only(ros_image, "COPY") for source in shlex.split(args)[:-1]]
    assert "requirements/runtime.txt" in ros_copies
    assert not {"requirements/dev.txt", "requirements/requirements.txt"} & set(ros_copies)
    pinned = {name for install in pip_installs(ros_image) for name in install.pins}
    assert not pinned & DEV_ONLY, f"test tools in the ROS image: {pinned & DEV_ONLY}"


# ---- the pip image ----

def test_pip_image_is_the_makefile_set_up(pip_image: list[Instruction]) -> None:
    (base,) = only(pip_image, "FROM")
    python = makefile_variable("PYTHON")  # python3.11
    version = python.removeprefix("python")
    assert re.fullmatch(rf"python:{re.escape(version)}(\.\d+)?-slim-bookworm", base), base
    assert "sys.version_info[:2] != ({}, {})".format(*version.split(".")) in (
        ROOT / "scripts" / "setup_venv.sh").read_text()

    # What `make setup` needs from Debian (README: cmake, g++, make).
    assert {"cmake", "g++", "make"} <= apt_packages(pip_image)
    # The set-up is the Makefile's alone: no pip install of its own.
    assert pip_installs(pip_image) == []

    runs = [tokens for run in only(pip_image, "RUN") for tokens in shell_commands(run)]
    make_runs = [t[1:] for t in runs if t and t[0] == "make"]
    assert ["setup"] in make_runs
    assert exec_form(only(pip_image, "CMD")[0]) == ["make", "demo"]
    makefile = (ROOT / "Makefile").read_text()
    for target in {t for args in make_runs for t in args if "=" not in t} | {"demo"}:
        assert re.search(rf"^{target}:", makefile, re.MULTILINE), f"Makefile has no target {target}"


def test_pip_image_installs_from_the_same_requirement_files(pip_image: list[Instruction]) -> None:
    """Every set-up input of the Makefile is copied before the venv is made, and none is docker-ignored."""
    inputs = makefile_variable("SETUP_INPUTS").split()
    assert {"requirements/runtime.txt", "requirements/dev.txt", "requirements/constraints.txt"} <= set(inputs)
    copied: set[str] = set()
    order = [(i.keyword, i.args) for i in pip_image]
    venv_at = next(k for k, (kw, args) in enumerate(order) if kw == "RUN" and "make venv" in args)
    for keyword, args in order[:venv_at]:
        if keyword == "COPY":
            *sources, _ = shlex.split(args)
            for source in sources:
                copied.add(source.rstrip("/"))
                assert (ROOT / source).exists(), f"COPY {source}: no such file"
    for needed in [*inputs, "Makefile"]:
        assert needed in copied or str(Path(needed).parent) in copied, f"{needed} not copied before make venv"
    assert any(kw == "COPY" and shlex.split(args) == [".", "."] for kw, args in order[venv_at:]), "COPY . ."
    ignored = dockerignore(PIP_IMAGE)
    for needed in [*inputs, "Makefile", "ros_ws/src", "scripts/demo.sh", "bags/nephrectomy_scene", "tests"]:
        assert not is_ignored(needed, ignored), f"{needed} is docker-ignored"
    for host_only in (".venv", "ros_ws/build", "ros_ws/install", "out"):
        assert is_ignored(host_only, ignored), f"{host_only} would be copied into the image"


def dockerignore(dockerfile: Path) -> list[str]:
    """The root .dockerignore (both builders read it; a <Dockerfile>.dockerignore would take precedence)."""
    assert not dockerfile.with_name(dockerfile.name + ".dockerignore").exists(), "one .dockerignore, at the root"
    path = ROOT / ".dockerignore"
    assert path.is_file(), f"{path.name} missing"
    return [line.strip() for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")]


def is_ignored(relative: str, patterns: list[str]) -> bool:
    """Whether a path (or a parent directory of it) matches a .dockerignore pattern (no ! exceptions here)."""
    parts = Path(relative).parts
    candidates = ["/".join(parts[: k + 1]) for k in range(len(parts))]
    for pattern in patterns:
        assert not pattern.startswith("!"), "exceptions are not handled by this check"
        for candidate in candidates:
            if fnmatch.fnmatch(candidate, pattern) or (pattern.startswith("**/") and
                                                        fnmatch.fnmatch(Path(candidate).name, pattern[3:])):
                return True
    return False


# ---- the ROS image ----

def test_ros_image_provides_every_runtime_requirement_as_rosdep_does(ros_image: list[Instruction]) -> None:
    """Each runtime requirement comes from its rosdep key's resolution: an apt package, or pip at its pin."""
    requirements = parse_pins(RUNTIME)
    constraints = parse_pins(CONSTRAINTS)
    needed = {
        name: version for name, version in requirements.items()
        if not name.startswith("ros-jazzy-") and name not in FROM_APT and name not in DEV_ONLY
    }
    assert {"pin", "example-robot-data", "python-fcl", "numpy", "mcap", "matplotlib", "tqdm"} <= set(needed)
    unmapped = sorted(set(needed) - set(DISTRIBUTIONS))
    assert not unmapped, f"requirements without a rosdep key in tests/rosdep_keys.py DISTRIBUTIONS: {unmapped}"
    apt = apt_packages(ros_image)
    pinned: dict[str, str] = {}
    for install in pip_installs(ros_image):
        pinned.update(install.pins)
    for name, version in needed.items():
        installer, package = resolve_ubuntu(DISTRIBUTIONS[name])
        if installer == "apt":
            assert package in apt, f"{name}: rosdep installs apt {package}, the image does not"
            assert name not in pinned, f"{name} is pip-installed over apt's {package}"
        else:
            assert pinned.get(normalise(package)) == version, f"{name}: expected pip {package}=={version}"
    # Whatever else pip installs (the pip keys' own requirements) is at the constraints file's version.
    for name, version in pinned.items():
        assert constraints.get(name) == version, f"{name}=={version} disagrees with constraints.txt"
    copies = [shlex.split(args) for args in only(ros_image, "COPY")]
    assert any("requirements/constraints.txt" in c[:-1] for c in copies)
    for name in FROM_APT:
        if name in requirements:
            assert FROM_APT[name] in apt, f"{name}: expected apt package {FROM_APT[name]}"
    assert "python3-pip" in apt
    assert not any(n.startswith("ros-jazzy-") for n in pinned), "no PyPI ROS wheels in the apt-based image"


def test_ros_image_never_pip_installs_over_the_system_numpy(ros_image: list[Instruction]) -> None:
    """pip runs only in a --system-site-packages venv, with --no-deps and exact pins, then `pip check`."""
    env = env_of(ros_image)
    assert env.get("VIRTUAL_ENV") == VENV and env.get("PATH", "").startswith(f"{VENV}/bin:")
    runs = [tokens for run in only(ros_image, "RUN") for tokens in shell_commands(run)]
    venvs = [t for t in runs if t[:3] == ["python3", "-m", "venv"]]
    assert venvs and all("--system-site-packages" in t for t in venvs), "the venv must see the apt packages"
    installs = pip_installs(ros_image)
    assert installs, "Dockerfile.ros installs nothing with pip"
    for install in installs:
        assert "numpy" not in install.pins and "numpy" not in install.unpinned, "numpy is pip-installed"
        assert not install.unpinned, f"unpinned pip requirement(s) {install.unpinned}"
        assert not install.requirement_files, "the cp311 requirements file does not apply to the ROS image"
        for constraint in install.constraints:
            assert Path(constraint).name == CONSTRAINTS.name
        # --no-deps: the resolver never pulls a second numpy (or packaging, ...) in over the system ones.
        assert "--no-deps" in install.options
        for forbidden in ("--break-system-packages", "--ignore-installed", "--user", "--target", "--prefix"):
            assert forbidden not in install.options, f"pip {forbidden} writes over the system site"
    pip_runs = [t for t in runs if "pip" in t and "install" in t]
    venv_python = {f"{VENV}/bin/python", "$VIRTUAL_ENV/bin/python"}
    assert pip_runs and all(t[0] in venv_python for t in pip_runs), f"pip outside the venv: {pip_runs}"
    assert any(t[0] in venv_python and t[-2:] == ["pip", "check"] for t in runs), "no pip check after the installs"
    # Installed with apt: every ROS package's numpy (ros-jazzy-pinocchio's bindings are built against it).
    assert {"python3-numpy", "ros-jazzy-pinocchio", "python3-venv"} <= apt_packages(ros_image)


def test_parsers_see_a_pip_install_over_the_system_numpy(tmp_path: Path) -> None:
    """The check above on a Dockerfile that does what issue 13 found (numpy 2 over Ubuntu's) fails."""
    bad = tmp_path / "Dockerfile"
    bad.write_text("FROM x\nRUN python3 -m pip install --break-system-packages --ignore-installed numpy==2.4.6\n")
    (install,) = pip_installs(parse_dockerfile(bad))
    assert install.pins == {"numpy": "2.4.6"} and "--ignore-installed" in install.options
    with pytest.raises(AssertionError):
        test_ros_image_never_pip_installs_over_the_system_numpy(parse_dockerfile(bad))


def test_ros_image_has_the_packages_dependencies(ros_image: list[Instruction]) -> None:
    """Every package.xml key, resolved as rosdep does on Ubuntu, is installed (apt or the venv's pip)."""
    apt = apt_packages(ros_image)
    pinned = {name for install in pip_installs(ros_image) for name in install.pins}
    for name, directory in workspace_packages().items():
        xml = (directory / "package.xml").read_text()
        for dependency in re.findall(r"<(?:\w+_)?depend>\s*([^<\s]+)\s*</", xml):
            if dependency in workspace_packages() or dependency in IN_ROS_BASE:
                continue
            installer, package = resolve_ubuntu(dependency)
            installed = package in apt if installer == "apt" else normalise(package) in pinned
            assert installed, f"{name} depends on {dependency}: {installer} {package} not installed"


def test_ros_image_builds_the_workspace_with_colcon(ros_image: list[Instruction]) -> None:
    (base,) = only(ros_image, "FROM")
    assert base == "ros:jazzy-ros-base"
    copies = [shlex.split(args) for args in only(ros_image, "COPY")]
    (workdir,) = only(ros_image, "WORKDIR")
    assert ["ros_ws/src/", "src/"] in copies or ["ros_ws/src", "src"] in copies
    builds = []
    for run in only(ros_image, "RUN"):
        commands = shell_commands(run)
        for k, tokens in enumerate(commands):
            # `python3 -m colcon`: the venv's python, so the executables' #! line is the venv's.
            if tokens[:4] == ["python3", "-m", "colcon", "build"]:
                # The distribution's environment is sourced in the same shell, before the build.
                assert any(t[:2] == ["source", "/opt/ros/jazzy/setup.bash"] for t in commands[:k])
                builds.append(tokens)
    (build,) = builds
    assert build[build.index("--base-paths") + 1] == "src"
    selected = build[build.index("--packages-select") + 1:]
    selected = selected[: next((k for k, t in enumerate(selected) if t.startswith("-")), len(selected))]
    assert sorted(selected) == sorted(workspace_packages()), "colcon builds other packages than ros_ws/src has"
    # The entry point sources the workspace that was built (WORKDIR/install).
    entrypoint = exec_form(only(ros_image, "ENTRYPOINT")[0])
    (script_copy,) = [c for c in copies if c[-1] == entrypoint[0]]
    script = (ROOT / script_copy[0]).read_text()
    assert f"source {workdir}/install/setup.bash" in script and 'exec "$@"' in script
    assert "/opt/ros/" in script


def test_ros_image_launches_an_installed_launch_file(ros_image: list[Instruction]) -> None:
    command = exec_form(only(ros_image, "CMD")[0])
    assert command[:2] == ["ros2", "launch"] and len(command) >= 4
    package, launch_file = command[2], command[3]
    packages = workspace_packages()
    assert package in packages
    assert (packages[package] / "launch" / launch_file).is_file()
    setup_py = (packages[package] / "setup.py").read_text()
    assert re.search(r"share/\{PACKAGE\}/launch\"?,\s*sorted\(glob\(\"launch/\*\.py\"\)\)", setup_py), \
        "setup.py no longer installs launch/*.py into share/<package>/launch"
    # The bag the README plays is in the image (relative to WORKDIR).
    copies = [shlex.split(args) for args in only(ros_image, "COPY")]
    assert ["bags/", "bags/"] in copies and (ROOT / "bags" / "nephrectomy_scene" / "metadata.yaml").is_file()
    ignored = dockerignore(ROS_IMAGE)
    for needed in ("ros_ws/src", "requirements/constraints.txt", "bags/nephrectomy_scene", "docker/ros_entrypoint.sh"):
        assert not is_ignored(needed, ignored), needed


# ---- both ----

@pytest.mark.parametrize("dockerfile", [PIP_IMAGE, ROS_IMAGE], ids=lambda p: p.name)
def test_discovery_stays_on_localhost(dockerfile: Path) -> None:
    env = env_of(parse_dockerfile(dockerfile))
    assert env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"
    assert makefile_variable("export ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"


def test_readme_commands_name_what_exists() -> None:
    readme = (DOCKER / "README.md").read_text()
    assert "docker build -f docker/Dockerfile -t incision-planner ." in readme
    assert "docker build -f docker/Dockerfile.ros -t incision-planner-ros ." in readme
    service = re.search(r'^SERVICE = "([^"]+)"', (ROOT / "ros_ws/src/incision_planner/incision_planner/ros/topics.py")
                        .read_text(), re.MULTILINE)
    srv = ROOT / "ros_ws/src/incision_msgs_py/srv/PlanIncision.srv"
    assert service and srv.is_file() and re.search(r"^bool record\b", srv.read_text(), re.MULTILINE)
    # the service's name in the root namespace (the table's names are relative: topics.py)
    assert f'ros2 service call /{service.group(1)} incision_msgs_py/srv/PlanIncision "{{record: true}}"' in readme
    assert "ros2 bag play bags/nephrectomy_scene" in readme
