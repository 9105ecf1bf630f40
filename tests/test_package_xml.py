"""package.xml names every runtime dependency of the planner package by its rosdep key, and nothing unknown.

The package's third-party imports are found by an AST scan of every module under incision_planner/ and of its
launch files (stdlib and the package itself excluded; imports inside functions count, since an optional reader
that fails only when called is still a dependency). They map to rosdep keys through tests/rosdep_keys.py,
the one table: a new import without a row, or a row without its ``<exec_depend>``, fails here.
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
