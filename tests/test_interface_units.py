"""The interface files (.msg/.srv/.action of incision_msgs_py) follow REP 103: SI units, typed values, units stated.

Every field is read from the files as text (no build needed): no field name ends in a non-SI unit (``_deg``,
``_mm``, ...), every string field is one of the known text fields (names, ids, paths, messages, the documented
JSON extras) and none documents a list of numbers, and every field with a physical unit says its unit in its
comment (the comment on its line and the comment lines right below it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
INTERFACES = ROOT / "ros_ws" / "src" / "incision_msgs_py"
FILES = sorted([*INTERFACES.glob("msg/*.msg"), *INTERFACES.glob("srv/*.srv"), *INTERFACES.glob("action/*.action")])

NON_SI_SUFFIXES = ("_deg", "_degrees", "_mm", "_cm", "_ms", "_us", "_ns", "_deg_s", "_mm_s")
UNIT_SUFFIXES = {"_m": "m", "_s": "s", "_rad": "rad", "_rad_s": "rad/s"}
# Types whose values are positions or displacements: their unit must be stated.
SPATIAL_TYPES = {"geometry_msgs/Point", "geometry_msgs/Vector3", "geometry_msgs/Pose", "geometry_msgs/PoseArray",
                 "geometry_msgs/PointStamped"}
# Float fields with a physical unit that their name does not carry.
PHYSICAL = {"step", "dt", "tumour_radius", "shaft_length", "link_lengths", "dh_d", "dh_a", "dh_alpha", "d_c", "d_0",
            "tip_error_bound", "rcm_error_bound", "wrist_rpy", "base_xyz", "base_rpy", "mount_xyz", "seed_q", "yaw",
            "base_yaw", "body_vertices", "positions"}
# Float fields without a unit (weights, costs, gains of the paper's equations, probabilities, factors).
DIMENSIONLESS = {"a", "k1", "k2", "d1", "d2", "w_x", "w_tau", "w_a", "w_delta", "values", "f", "f_f", "f_delta",
                 "f_kappa", "kappa_max", "kappa_mean", "term_values", "set_values", "k_rep", "ik_tolerance",
                 "robust_p_feasible", "nominal_p_feasible", "p_feasible", "f_mean", "f_p90", "f_worst", "f_nominal",
                 "value", "factor_range_low", "factor_range_high", "low_factor", "high_factor", "weight_factor_low",
                 "weight_factor_high", "convergence_max_relative_f_change"}
# The string fields: identifiers, names, labels, paths, messages, and the two documented JSON extras.
TEXT_FIELDS = {"plan_id", "message", "reason_text", "bag_path", "bag_dir", "model", "urdf_path", "flange_frame",
               "worker", "session_id", "forbidden_from", "report_path", "names", "term_names", "set_names",
               "joint_axes", "joint_names", "plans", "weight", "reason", "settings_json", "studies_json",
               "forbidden_region", "forbidden_region_names", "topic", "topics", "type", "types", "frame_ids",
               "missing"}
JSON_EXTRAS = {"settings_json", "studies_json"}
UNIT_WORDS = re.compile(r"(?<![\w/])(m|s|rad|rad/s|m/s|metres|seconds|radians|SI)(?![\w/])")
NUMBER_LIST = re.compile(r"\w+:\w+:\w+|\w+,\w+,\w+|\[\s*,|;\.\.\.")
FLOATS = {"float32", "float64"}


@dataclass(frozen=True)
class Field:
    file: str
    type: str
    name: str
    comment: str

    @property
    def base_type(self) -> str:
        return re.sub(r"\[\d*\]$", "", self.type)


def fields(path: Path) -> list[Field]:
    """The fields (not constants) of an interface file, each with its comment and the comment lines under it."""
    found: list[Field] = []
    for line in path.read_text().splitlines():
        code, _, comment = line.partition("#")
        if not code.strip():
            if found and comment and line.startswith(" "):  # a continuation of the field above's comment
                last = found[-1]
                found[-1] = Field(last.file, last.type, last.name, f"{last.comment} {comment.strip()}")
            continue
        if code.strip() == "---":
            continue
        parts = code.split()
        if "=" in code or len(parts) < 2:  # a constant
            continue
        found.append(Field(path.name, parts[0], parts[1], comment.strip()))
    return found


ALL = [f for path in FILES for f in fields(path)]


def test_the_files_are_read() -> None:
    assert {p.name for p in FILES} >= {"PlanIncision.srv", "PlanIncision.action", "PlanResult.msg", "BasePose.msg"}
    names = {(f.file, f.name) for f in ALL}
    assert ("PlanIncision.srv", "reg_rot_sigma_rad") in names and ("BasePose.msg", "yaw") in names
    assert len(ALL) > 150


@pytest.mark.parametrize("field", ALL, ids=lambda f: f"{f.file}:{f.name}")
def test_no_non_si_unit_in_a_name(field: Field) -> None:
    assert not field.name.endswith(NON_SI_SUFFIXES), f"{field.file}: {field.name}: not an SI unit (REP 103)"


@pytest.mark.parametrize("field", [f for f in ALL if f.base_type in ("string", "wstring")],
                         ids=lambda f: f"{f.file}:{f.name}")
def test_strings_are_text_not_numbers(field: Field) -> None:
    assert field.name in TEXT_FIELDS, (f"{field.file}: string {field.name}: not a known text field (a value with "
                                       "numbers in it takes a typed field)")
    assert not NUMBER_LIST.search(field.comment), f"{field.file}: {field.name}: documents a list of numbers"
    if field.name in JSON_EXTRAS:
        assert "JSON, a documented extra" in field.comment, f"{field.file}: {field.name}"


def _needs_unit(field: Field) -> bool:
    if field.base_type in SPATIAL_TYPES or field.name in PHYSICAL:
        return True
    if any(field.name.endswith(suffix) for suffix in UNIT_SUFFIXES):
        return field.base_type in FLOATS
    return False


@pytest.mark.parametrize("field", [f for f in ALL if f.base_type in FLOATS | SPATIAL_TYPES],
                         ids=lambda f: f"{f.file}:{f.name}")
def test_every_physical_field_states_its_unit(field: Field) -> None:
    if _needs_unit(field):
        assert UNIT_WORDS.search(field.comment), f"{field.file}: {field.name}: its comment states no unit"
        for suffix, unit in sorted(UNIT_SUFFIXES.items(), key=lambda item: -len(item[0])):
            if field.name.endswith(suffix):
                assert re.search(rf"(?<![\w/]){re.escape(unit)}(?![\w/])", field.comment), (
                    f"{field.file}: {field.name}: named in {unit}, its comment does not say {unit}")
                break
    else:
        assert field.name in DIMENSIONLESS, (f"{field.file}: {field.name}: a float field neither named with its "
                                             "unit, known physical, nor known dimensionless")
