"""package.xml names every runtime dependency of the planner package by its rosdep key, and nothing unknown.

The package's third-party imports are found by an AST scan of every module under incision_planner/ and of its
launch files (stdlib and the package itself excluded; imports inside functions count, since an optional reader
that fails only when called is still a dependency). They map to rosdep keys through tests/rosdep_keys.py,
the one table: a new import without a row, or a row without its ``<exec_depend>``, fails here. And the
distribution behind each import is installed by requirements/runtime.txt alone (the Dockerfiles install no more).
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml
from rosdep_keys import BUILD_ONLY_MODULES, IMPORTS, PROJECT_ROSDEP, RESOURCES, is_ros_package, resolve_ubuntu

ROOT = Path(__file__).resolve().parent.parent
PACKAGE_DIR = ROOT / "ros_ws" / "src" / "incision_planner"
PACKAGE_XML = PACKAGE_DIR / "package.xml"
OWN = "incision_planner"


def third_party_imports(source: str) -> set[str]:
    """Top-level names of the absolute imports in a module's source that are neither stdlib nor this package."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names |= {alias.name.partition(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.partition(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n != OWN and n != "__future__"}


def package_imports() -> dict[str, list[str]]:
    """{import name: modules importing it} over the package's modules and launch files."""
    found: dict[str, list[str]] = {}
    modules = sorted((PACKAGE_DIR / OWN).rglob("*.py")) + sorted((PACKAGE_DIR / "launch").glob("*.py"))
    for path in modules:
        for name in third_party_imports(path.read_text()):
            found.setdefault(name, []).append(str(path.relative_to(PACKAGE_DIR)))
    return found


def declared() -> dict[str, set[str]]:
    """{dependency tag: keys} of package.xml (format 3: depend, exec_depend, test_depend, ...)."""
    root = ET.parse(PACKAGE_XML).getroot()
    tags: dict[str, set[str]] = {}
    for element in root:
        if isinstance(element.tag, str) and element.tag.endswith("depend"):
            tags.setdefault(element.tag, set()).add((element.text or "").strip())
    return tags


def runtime_keys() -> set[str]:
    tags = declared()
    return tags.get("exec_depend", set()) | tags.get("depend", set())


def test_the_scan_finds_imports_and_skips_stdlib_and_own() -> None:
    source = ("from __future__ import annotations\nimport os, numpy.linalg as la\nfrom yaml import safe_load\n"
              "from .core import x\nfrom incision_planner.core import y\ndef f():\n    import nibabel\n")
    assert third_party_imports(source) == {"numpy", "yaml", "nibabel"}


def test_every_import_has_a_key_declared_in_package_xml() -> None:
    keys = runtime_keys()
    imports = package_imports()
    unknown = {name: where for name, where in imports.items() if name not in IMPORTS and name not in BUILD_ONLY_MODULES}
    assert not unknown, f"imports without a rosdep key in tests/rosdep_keys.py IMPORTS: {unknown}"
    missing = {IMPORTS[name]: where for name, where in imports.items() if name in IMPORTS and IMPORTS[name] not in keys}
    assert not missing, f"package.xml lacks <exec_depend> for {missing}"
    # What the nodes need that the pip set-up used to hide (issue 13): the scan must see these.
    assert {"pinocchio", "numpy", "yaml", "mcap", "numba", "matplotlib", "rcl_interfaces", "builtin_interfaces",
            "ament_index_python", "rosidl_parser", "launch", "launch_ros"} <= set(imports)


def test_every_declared_key_is_in_the_table() -> None:
    known = set(IMPORTS.values()) | set(RESOURCES)
    unknown = sorted(runtime_keys() - known)
    assert not unknown, f"package.xml names {unknown}, which tests/rosdep_keys.py does not map"
    for key in RESOURCES:
        assert key in runtime_keys(), f"{key} ({RESOURCES[key]}) is not in package.xml"


def test_every_key_resolves_on_ubuntu() -> None:
    """Each key is a ROS package of Jazzy, a rosdistro key, or one of rosdep/incision_planner.yaml."""
    for key in sorted(runtime_keys() | declared().get("test_depend", set())):
        resolution = resolve_ubuntu(key)
        assert resolution.installer in ("apt", "pip"), key
        if resolution.installer == "pip":
            assert key.endswith("-pip"), f"{key}: rosdistro's convention names pip keys *-pip"


def test_project_rosdep_file_defines_only_keys_rosdistro_lacks() -> None:
    """Every key there is used by package.xml and follows rosdep's layout (os -> [apt packages] or pip)."""
    data = yaml.safe_load(PROJECT_ROSDEP.read_text())
    assert set(data) <= runtime_keys(), f"unused keys in {PROJECT_ROSDEP.name}: {sorted(set(data) - runtime_keys())}"
    for key, platforms in data.items():
        assert not is_ros_package(key), key
        assert {"debian", "ubuntu"} <= set(platforms), f"{key}: no debian/ubuntu rule"
        for os_name, rule in platforms.items():
            assert isinstance(rule, list) or (set(rule) == {"pip"} and rule["pip"]["packages"]), (key, os_name)


def test_maintainer_is_a_project_address() -> None:
    setup_py = (PACKAGE_DIR / "setup.py").read_text()
    for xml in sorted((ROOT / "ros_ws" / "src").glob("*/package.xml")):
        (maintainer,) = ET.parse(xml).getroot().iter("maintainer")
        email = maintainer.get("email", "")
        assert email and not email.endswith(("example.com", "example.org")), f"{xml}: placeholder e-mail {email!r}"
        assert f'maintainer_email="{email}"' in setup_py


def runtime_closure() -> set[str]:
    """Normalised names of every distribution that installing requirements/runtime.txt installs: its pins and,
    from the installed metadata, their requirements (with the extras a pin asks for), transitively."""
    import re
    from importlib import metadata

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    lines = (ROOT / "requirements" / "runtime.txt").read_text().splitlines()
    todo = [Requirement(line.split("#")[0].strip()) for line in lines
            if line.split("#")[0].strip() and not line.startswith("-")]
    seen: set[str] = set()
    while todo:
        requirement = todo.pop()
        name = canonicalize_name(requirement.name)
        if name in seen and not requirement.extras:
            continue
        seen.add(name)
        try:
            requires = metadata.distribution(name).requires or []
        except metadata.PackageNotFoundError:
            continue
        for text in requires:
            child = Requirement(text)
            markers_ok = child.marker is None or any(
                child.marker.evaluate({"extra": extra}) for extra in (requirement.extras or {""}))
            if markers_ok and not re.fullmatch(r"\s*", child.name):
                todo.append(Requirement(child.name + ("[" + ",".join(child.extras) + "]" if child.extras else "")))
    return seen


def owners_of_module(name: str) -> set[str]:
    """Distributions whose installed files hold module ``name`` (for wheels that install a package under a
    prefix of their own and a .pth, e.g. pin's pinocchio, which top_level.txt does not name)."""
    import importlib.util
    from importlib import metadata

    from packaging.utils import canonicalize_name

    spec = importlib.util.find_spec(name)
    origin = Path(spec.origin).resolve() if spec is not None and spec.origin else None
    if origin is None:
        return set()
    owners = set()
    for dist in metadata.distributions():
        for file in dist.files or []:
            if file.name == origin.name and Path(dist.locate_file(file)).resolve() == origin:
                owners.add(canonicalize_name(dist.metadata["Name"]))
    return owners


def test_a_venv_from_the_runtime_requirements_alone_has_every_import() -> None:
    """The Dockerfiles install requirements/runtime.txt only: every distribution that provides one of the
    package's imports must be installed by it (pinned there or required by a pin), not only by dev.txt."""
    from importlib import metadata

    from packaging.utils import canonicalize_name

    providers = metadata.packages_distributions()
    closure = runtime_closure()
    missing = {}
    for name, users in package_imports().items():
        if name in BUILD_ONLY_MODULES or name == "incision_msgs_py":  # colcon-built here; the workspace's own
            continue
        if all(user.startswith("launch/") for user in users):  # `ros2 launch` needs a full ROS install (no
            continue  # launch wheels exist); the ROS image's rosdep installs launch and launch_ros
        dists = {canonicalize_name(d) for d in providers.get(name, [])} or owners_of_module(name)
        assert dists, f"import {name!r} (in {users[0]}): no installed distribution provides it"
        if not dists & closure:
            missing[name] = sorted(dists)
    assert not missing, f"imports whose distribution only dev.txt installs: {missing}"
    assert not {"mypy", "ruff", "hypothesis"} & closure  # dev-only tools: the closure is not everything installed
