"""Plan report: heat maps (cells, optimum, exclusions, log floor read back from the PNG pixels), the 3-D scene
with the re-simulated trace, report.md, and the CLI's --report."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.image import imread

from incision_planner.core.engines import reference_rollout
from incision_planner.core.model import Candidates
from incision_planner.core.plan_document import plan_to_json
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import plan_scene
from incision_planner.report import optimal_trace, write_report
from incision_planner.report import trace as trace_module
from incision_planner.report.figures import (
    HEATMAP_SIZE_PX,
    HEATMAPS_SIZE_PX,
    SCENE_SIZE_PX,
    colourbar_label,
    save_heatmap,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
RED, CYAN = (1.0, 0.0, 0.0), (0.0, 1.0, 1.0)
TOL = 0.03  # 8-bit PNG quantisation, well below the distance between any two colours compared here

# The synthetic 10 x 6 plan: F = 10^(a(i, j)) with distinct exponents, the least at OPTIMUM, two cells excluded,
# F_f = 0 on FLOOR_CELLS (and 1e-12, below the floor, on TINY_CELL), as the paper's Fig. 5 setting.
OPTIMUM = (4, 3)
EXCLUDED = {(9, 6), (10, 6)}
FLOOR_CELLS = {(1, 1), (2, 1), (1, 2)}
TINY_CELL = (2, 2)


def _f_exponent(i: int, j: int) -> float:
    if (i, j) == OPTIMUM:
        return -1.0
    return 0.3 * i + 0.05 * j + 0.01 * i * j  # distinct for every cell of the grid


def _f_f(i: int, j: int) -> float:
    if (i, j) in FLOOR_CELLS:
        return 0.0
    if (i, j) == TINY_CELL:
        return 1e-12
    return 10.0 ** (-3 + 0.4 * i + 0.1 * j)


def synthetic_plan(*, on_grid: bool = True) -> dict[str, Any]:
    rows = []
    for k, (i, j) in enumerate((i, j) for i in range(1, 11) for j in range(1, 7)):
        feasible = (i, j) not in EXCLUDED
        point = [-0.29, -0.0944 + 0.01 * i, 0.75 + 0.01 * j]
        rows.append({
            "candidate_id": k, "index": [i, j] if on_grid else [-1, -1], "point": point, "feasible": feasible,
            "reason": "feasible" if feasible else "violates_forbidden_region",
            "reason_text": "" if feasible else "step 3000: link 0 is 1.9 mm from the forbidden region | x",
            "F": 10.0 ** _f_exponent(i, j) if feasible else None,
            "F_f": _f_f(i, j) if feasible else None, "F_delta": 0.0 if feasible else None,
            "F_kappa": 50.0 + i + j if feasible else None, "kappa_max": 7.0 if feasible else None,
            "kappa_mean": 6.0 if feasible else None, "max_rcm_error_m": 1e-6, "max_tip_error_m": 2e-6,
            "min_forbidden_distance_m": 0.005, "steps_done": 5000 if feasible else 3000,
        })
    best = next(r for r in rows if tuple(r["index"]) == OPTIMUM) if on_grid else rows[(OPTIMUM[0] - 1) * 6 + 2]
    return {
        "optimal": {key: best[key] for key in ("candidate_id", "index", "point", "F", "F_f", "F_delta", "F_kappa")},
        "candidates": rows,
        "excluded": {"violates_forbidden_region": len(EXCLUDED)},
        "settings": {"scene": "test grid, synthetic", "frame_id": "base_link", "steps": 5000, "dt": 0.002},
        "wall_time_s": 1.5,
    }


def _rgb(image: np.ndarray, xy: tuple[float, float]) -> np.ndarray:
    x, y = xy
    return image[int(y), int(x), :3]


def _close(colour: np.ndarray, expected: tuple[float, ...] | np.ndarray) -> bool:
    return bool(np.max(np.abs(np.asarray(colour) - np.asarray(expected)[:3])) < TOL)


def _expected_viridis(values: dict[int, float], floor: float = 1e-9) -> dict[int, np.ndarray]:
    """The colour of each value, recomputed from the inputs: viridis over [min, max] of log10(max(v, floor))."""
    logs = {k: math.log10(max(v, floor)) for k, v in values.items()}
    lo, hi = min(logs.values()), max(logs.values())
    cmap = colormaps["viridis"]
    return {k: np.asarray(cmap((v - lo) / (hi - lo)))[:3] for k, v in logs.items()}


def _assert_png(path: Path, size: tuple[int, int]) -> np.ndarray:
    assert path.is_file()
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    image = imread(path)
    assert image.shape[:2] == (size[1], size[0]), f"{path.name}: {image.shape}"
    return image


def test_documented_sizes() -> None:
    assert HEATMAP_SIZE_PX == (800, 600) and HEATMAPS_SIZE_PX == (1400, 1100) and SCENE_SIZE_PX == (1400, 700)


def test_f_heatmap_cells_optimum_and_exclusions(tmp_path: Path) -> None:
    plan = synthetic_plan()
    shown = save_heatmap(plan, "F", tmp_path / "F.png")
    image = _assert_png(shown.path, HEATMAP_SIZE_PX)
    rows = {r["candidate_id"]: r for r in plan["candidates"]}
    assert shown.on_grid and set(shown.cell_centres_px) == set(rows)

    # Geometry of the returned centres: i grows to the right, j upwards, evenly spaced, inside the image.
    by_index = {tuple(r["index"]): shown.cell_centres_px[k] for k, r in rows.items()}
    dx = by_index[(2, 1)][0] - by_index[(1, 1)][0]
    dy = by_index[(1, 1)][1] - by_index[(1, 2)][1]
    assert dx > 10 and dy > 10 and abs(dx - dy) < 1.0  # square cells
    for (i, j), (x, y) in by_index.items():
        assert 0 <= x < HEATMAP_SIZE_PX[0] and 0 <= y < HEATMAP_SIZE_PX[1]
        assert abs(x - (by_index[(1, 1)][0] + (i - 1) * dx)) < 1.0
        assert abs(y - (by_index[(1, 1)][1] - (j - 1) * dy)) < 1.0

    # Every cell's centre pixel has the colour of its own value (the values are all distinct, so a wrong
    # centre would land on another colour); excluded ones are red.
    feasible = {k: r["F"] for k, r in rows.items() if r["feasible"]}
    expected = _expected_viridis(feasible)
    for k, r in rows.items():
        colour = _rgb(image, shown.cell_centres_px[k])
        if r["feasible"]:
            assert _close(colour, expected[k]), (r["index"], colour, expected[k])
        else:
            assert _close(colour, RED), (r["index"], colour)

    # The optimum is the marked one: cyan on its outline; the same spot of every other cell is not cyan.
    best = plan["optimal"]["candidate_id"]
    assert shown.optimum_id == best and shown.optimum_outline_px is not None
    assert _close(_rgb(image, shown.optimum_outline_px), CYAN)
    ox = shown.optimum_outline_px[0] - shown.cell_centres_px[best][0]
    oy = shown.optimum_outline_px[1] - shown.cell_centres_px[best][1]
    assert -0.5 * dx < ox < 0 and abs(oy) < 1.0  # on the cell's left side, inside the cell
    for k, (x, y) in shown.cell_centres_px.items():
        if k != best:
            assert not _close(_rgb(image, (x + ox, y + oy)), CYAN), rows[k]["index"]
    # The optimum's value is the least: the low end of the colour map.
    assert _close(_rgb(image, shown.cell_centres_px[best]), colormaps["viridis"](0.0))


def test_zero_values_get_the_floor_colour(tmp_path: Path) -> None:
    plan = synthetic_plan()
    shown = save_heatmap(plan, "F_f", tmp_path / "F_f.png")
    image = _assert_png(shown.path, HEATMAP_SIZE_PX)
    rows = {r["candidate_id"]: r for r in plan["candidates"]}
    floor_colour = np.asarray(colormaps["viridis"](0.0))[:3]  # log10(1e-9) = -9 is the least value shown
    expected = _expected_viridis({k: r["F_f"] for k, r in rows.items() if r["feasible"]})
    for k, r in rows.items():
        colour = _rgb(image, shown.cell_centres_px[k])
        if tuple(r["index"]) in FLOOR_CELLS | {TINY_CELL}:
            assert _close(colour, floor_colour), r["index"]
        elif r["feasible"]:
            assert _close(colour, expected[k]) and not _close(colour, floor_colour), r["index"]
    assert "10^{-9}" in colourbar_label("F_f") and "log_{10}" in colourbar_label("F_f")


def test_constant_metric_still_renders(tmp_path: Path) -> None:
    shown = save_heatmap(synthetic_plan(), "F_delta", tmp_path / "F_delta.png")  # every feasible value 0
    image = _assert_png(shown.path, HEATMAP_SIZE_PX)
    colours = {tuple(np.round(_rgb(image, xy), 2)) for k, xy in shown.cell_centres_px.items()
               if synthetic_plan()["candidates"][k]["feasible"]}
    assert len(colours) == 1


def test_candidates_off_the_grid_are_scattered(tmp_path: Path) -> None:
    plan = synthetic_plan(on_grid=False)
    shown = save_heatmap(plan, "F", tmp_path / "F.png")
    image = _assert_png(shown.path, HEATMAP_SIZE_PX)
    assert not shown.on_grid
    rows = {r["candidate_id"]: r for r in plan["candidates"]}
    expected = _expected_viridis({k: r["F"] for k, r in rows.items() if r["feasible"]})
    for k, r in rows.items():
        colour = _rgb(image, shown.cell_centres_px[k])
        assert _close(colour, expected[k] if r["feasible"] else RED), (k, colour)


def test_report_md_lists_optimum_every_candidate_and_exclusions(tmp_path: Path) -> None:
    plan = synthetic_plan()
    scene = builtin_scene()
    scene = replace(scene, name="test grid, synthetic")
    files = write_report(plan, scene, tmp_path / "r", resimulate=False)
    for key in ("F", "F_f", "F_delta", "F_kappa"):
        assert files.heatmaps[key].path == tmp_path / "r" / f"heatmap_{key}.png"
        _assert_png(files.heatmaps[key].path, HEATMAP_SIZE_PX)
    _assert_png(tmp_path / "r" / "heatmaps.png", HEATMAPS_SIZE_PX)
    _assert_png(tmp_path / "r" / "scene_3d.png", SCENE_SIZE_PX)
    text = files.report_md.read_text()
    assert "synthetic" in text.lower()
    optimum = text.split("## Optimum", 1)[1].split("##", 1)[0]
    assert f"(i, j) = {OPTIMUM}" in optimum
    assert f"candidate {plan['optimal']['candidate_id']}" in optimum
    exclusions = text.split("## Exclusions", 1)[1].split("##", 1)[0]
    assert "| violates forbidden region | 2 |" in exclusions
    assert all(f"({i}, {j})" in exclusions for i, j in EXCLUDED)
    table = text.split("## Candidates", 1)[1].split("##", 1)[0]
    body = [line for line in table.splitlines() if re.match(r"\|[^|]*\| \d+ \|", line)]
    assert len(body) == len(plan["candidates"])
    for line, row in zip(body, plan["candidates"], strict=True):
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        assert len(cells) == 13, line  # the escaped pipe of the reason text does not split the row
        assert int(cells[1]) == row["candidate_id"] and cells[2] == f"({row['index'][0]}, {row['index'][1]})"
        assert (cells[0] != "") == (row["candidate_id"] == plan["optimal"]["candidate_id"])
        if row["feasible"]:
            assert math.isclose(float(cells[5]), row["F"], rel_tol=1e-3)
        else:
            assert cells[5] == "-" and "violates forbidden region" in cells[4]
    for name in ("heatmaps.png", "heatmap_F.png", "scene_3d.png"):
        assert f"]({name})" in text
    assert "`steps`: 5000" in text


def test_report_without_feasible_candidate(tmp_path: Path) -> None:
    plan = synthetic_plan()
    for row in plan["candidates"]:
        row.update(feasible=False, reason="ik_failed", F=None, F_f=None, F_delta=None, F_kappa=None)
    plan["optimal"] = None
    files = write_report(plan, replace(builtin_scene(), name="test grid, synthetic"), tmp_path)
    assert files.trace is None and "No feasible candidate" in files.report_md.read_text()
    image = _assert_png(files.heatmaps["F"].path, HEATMAP_SIZE_PX)
    assert all(_close(_rgb(image, xy), RED) for xy in files.heatmaps["F"].cell_centres_px.values())


@pytest.fixture(scope="module")
def real_plan() -> tuple[Any, dict[str, Any]]:
    """Four cells of the paper's grid (with their indices: a grid with holes) over 200 steps."""
    scene = builtin_scene()
    grid = scene.candidates
    keep = [0, 9, 13, 59]
    scene = replace(scene.with_candidates(Candidates(points=grid.points[keep], indices=grid.indices[keep])),
                    settings=replace(scene.settings, steps=200))
    return scene, plan_to_json(plan_scene(scene))


def test_real_plan_report_and_trace(real_plan, tmp_path: Path) -> None:
    scene, plan = real_plan
    assert plan["optimal"] is not None
    files = write_report(plan, scene, tmp_path, rollout=reference_rollout)
    trace = files.trace
    assert trace is not None and trace.outcome == "feasible" and len(trace) >= 100
    assert trace.index == tuple(plan["optimal"]["index"])
    # What was put in: the incision is an RCM (shaft line through it) and the tip starts on the path.
    axis = trace.p_s - trace.p_w
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    offset = trace.point - trace.p_w
    distance = np.linalg.norm(offset - np.sum(offset * axis, axis=1, keepdims=True) * axis, axis=1)
    assert np.max(distance) < scene.settings.rcm_error_bound
    assert np.linalg.norm(trace.p_e[0] - scene.path_poses[0, :3]) < 1e-6
    assert np.allclose(trace.link_ends[:, -1], trace.p_e) and np.allclose(trace.link_ends[:, 0], trace.p_s)
    assert np.allclose(np.linalg.norm(trace.p_s - trace.p_w, axis=1), scene.settings.chain.tool.shaft_length)

    image = _assert_png(files.scene_3d, SCENE_SIZE_PX)[..., :3]
    def count(rgb: tuple[float, float, float], tol: float = 0.12) -> int:
        return int(np.sum(np.max(np.abs(image - np.asarray(rgb)), axis=2) < tol))
    assert count((0.84, 0.15, 0.16)) > 50  # forbidden cloud (red)
    assert count((0.17, 0.63, 0.17)) > 50  # kidney (green)
    assert count((1.0, 0.0, 1.0)) > 20  # planned path (magenta)
    assert count((0.0, 0.0, 0.0), 0.05) > 20  # incision point, tip path (black)

    # The grid with holes: the four candidates' cells, the rest "no candidate".
    shown = files.heatmaps["F"]
    assert shown.on_grid and len(shown.cell_centres_px) == 4
    heat = imread(shown.path)
    assert _close(_rgb(heat, shown.optimum_outline_px), CYAN)
    text = files.report_md.read_text()
    assert f"(i, j) = ({plan['optimal']['index'][0]}, {plan['optimal']['index'][1]})" in text
    assert "re-simulated" in text and "synthetic" in text.lower()


def test_optimal_trace_refuses_what_it_cannot_trace(real_plan) -> None:
    scene, plan = real_plan
    with pytest.raises(ValueError, match="no optimal"):
        optimal_trace(scene, {**plan, "optimal": None})
    with pytest.raises(ValueError, match="made on scene"):
        optimal_trace(scene, {**plan, "settings": {**plan["settings"], "scene": "another"}})


def test_full_size_plan_renders(tmp_path: Path) -> None:
    """The 60-candidate plan, without the re-simulation: every figure and the table (its speed is measured by
    `make bench`, not asserted here: a timed assertion fails on a loaded machine)."""
    plan = synthetic_plan()
    files = write_report(plan, replace(builtin_scene(), name="test grid, synthetic"), tmp_path, resimulate=False)
    assert all(path.is_file() and path.stat().st_size > 0 for path in files.paths)
    assert (tmp_path / "report.md").read_text().count("\n| ") >= len(plan["candidates"])


def test_cli_report(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from incision_planner import cli

    # The reference engine: the test does not depend on the numba cache being warm.
    monkeypatch.setattr(trace_module, "default_rollout", lambda: reference_rollout)
    out = tmp_path / "report"
    code = cli.main(["--steps", "60", "--grid=-0.29,-0.0944,0.75:0.01:1-2:1-1", "--processes", "1", "--quiet",
                     "--json", str(tmp_path / "plan.json"), "--report", str(out)])
    assert code == 0
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert len(plan["candidates"]) == 2
    for name in ("report.md", "heatmaps.png", "heatmap_F.png", "heatmap_F_f.png", "heatmap_F_delta.png",
                 "heatmap_F_kappa.png", "scene_3d.png"):
        assert (out / name).is_file(), name
