"""``incision_scene build``: a scene directory (scene.json + .npy, what ``--scene`` reads) and a scene bag from
clinical files: label maps, meshes, point clouds, Slicer markups, a registration.

    incision_scene build --out DIR --tumour FILE[:LABEL][@LPS|@RAS] [--forbidden [NAME=]FILE[:LABEL][@LPS|@RAS] ...]
        [--organ ...] [--body ...] [--mesh-frame LPS|RAS] [--registration FILE [--registration-fixed lps-world|robot]]
        [--path-markups FILE | --path-csv FILE | --path-tilt DEG ...]
        [--candidates-markups FILE | --candidates-on-body STEP [--candidates-region BOX] | --grid ...]

A label is a value, a segment name (.seg.nrrd) or several joined by '+'. A mesh or point file (STL, OBJ, PLY,
PCD) is taken in the frame its @LPS/@RAS suffix states, else its SPACE= header (3D Slicer 4.11+), else
--mesh-frame; a file that states none is refused. Writes DIR/scene.json (each file's frame, unit and transform
under ``sources``), the arrays, DIR/body.stl (base frame, m) and DIR/scene_bag, into a temporary sibling renamed
to DIR only when all is written (a failed build leaves DIR as it was).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from ..core.clinical.build import BuildResult, BuildSpec, Source, build_scene
from ..core.clinical.frames import REGISTRATION_FIXED
from ..core.clinical.surfaces import FRAMES
from ..core.scene import write_scene
from ..core.validation import SceneInputError
from .plan import parse_grid
from .progress import Progress


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="incision_scene", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    build = commands.add_parser("build", help="build a scene directory and a scene bag from clinical files")
    build.add_argument("--out", type=Path, required=True, help="the scene directory to write")
    build.add_argument("--tumour", required=True, help="FILE[:LABEL][@LPS|@RAS] label map, mesh or point cloud")
    build.add_argument("--forbidden", action="append", default=[], metavar="[NAME=]FILE[:LABEL][@LPS|@RAS]",
                       help="a forbidden region (repeatable)")
    build.add_argument("--organ", help="FILE[:LABEL][@LPS|@RAS] the organ the tumour is on (the generated path's "
                                       "plane)")
    build.add_argument("--body", help="FILE[:LABEL][@LPS|@RAS] skin / abdominal wall, written as body.stl")
    build.add_argument("--mesh-frame", choices=FRAMES,
                       help="the frame of every mesh or point file (STL, OBJ, PLY, PCD) that states none: no "
                            "@LPS/@RAS suffix and no SPACE= header (3D Slicer before 4.11 saved RAS); default: "
                            "such a file is refused")
    build.add_argument("--registration", type=Path, help="image -> robot base: .txt 4x4, .json, ITK .tfm")
    build.add_argument("--registration-fixed", choices=tuple(REGISTRATION_FIXED),
                       help="an ITK .tfm's fixed space (the transform maps fixed -> image, the image LPS): "
                            f"lps-world = {REGISTRATION_FIXED['lps-world']}, the default; "
                            f"robot = {REGISTRATION_FIXED['robot']}")
    build.add_argument("--tumour-radius", type=float, default=0.0, help="rho in metres (0 = enclosing sphere)")
    build.add_argument("--path-markups", type=Path, help="the path as a markups curve with orientations")
    build.add_argument("--path-csv", type=Path, help="the path as base-frame poses x,y,z,qx,qy,qz,qw (m)")
    build.add_argument("--path-margin", type=float, default=0.001, help="generated path: metres outside rho")
    build.add_argument("--path-tilt", type=float, default=45.0, help="generated path: x_e to the plane, degrees")
    build.add_argument("--duration", type=float, default=10.0, help="t_o, the path's duration in seconds")
    build.add_argument("--candidates-markups", type=Path, help="port sites as a markups point list")
    build.add_argument("--candidates-on-body", type=float, default=0.0, metavar="STEP",
                       help="candidates on the --body surface, about STEP metres apart")
    build.add_argument("--candidates-region", metavar="X0,Y0,Z0,X1,Y1,Z1",
                       help="with --candidates-on-body: keep those inside this base-frame box (metres)")
    build.add_argument("--grid", help="eq 28 grid X,Y,Z:STEP:I0-I1:J0-J1 (write --grid=... when X is negative)")
    build.add_argument("--spacing-mm", type=float, default=1.0, help="surface sampling spacing (< d_c)")
    build.add_argument("--base-scene", type=Path, help="scene directory whose settings to take (default built-in)")
    build.add_argument("--name", default="clinical scene")
    build.add_argument("--no-bag", action="store_true", help="do not write the scene bag")
    return parser


def _region(text: str | None) -> tuple[float, float, float, float, float, float] | None:
    if text is None:
        return None
    values = [float(v) for v in text.split(",")]
    if len(values) != 6:
        raise SystemExit(f"--candidates-region: expected X0,Y0,Z0,X1,Y1,Z1, got {text!r}")
    x0, y0, z0, x1, y1, z1 = values
    return x0, y0, z0, x1, y1, z1


def _forbidden(text: str) -> Source:
    name, sep, rest = text.partition("=")
    return Source.parse(rest, name) if sep else Source.parse(text)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        print(f"incision_scene build: --out {out}: exists and is not a directory (a scene is a directory)",
              file=sys.stderr)
        return 2
    existing = next(parent for parent in out.absolute().parents if parent.exists())
    if not existing.is_dir():
        print(f"incision_scene build: --out {out}: {existing} is not a directory", file=sys.stderr)
        return 2
    try:
        spec = BuildSpec(
            forbidden=tuple(_forbidden(text) for text in args.forbidden), tumour=Source.parse(args.tumour, "tumour"),
            organ=Source.parse(args.organ, "organ") if args.organ else None,
            body=Source.parse(args.body, "body") if args.body else None, registration=args.registration,
            registration_fixed=args.registration_fixed, mesh_frame=args.mesh_frame,
            tumour_radius=args.tumour_radius, path_markups=args.path_markups, path_csv=args.path_csv,
            path_margin=args.path_margin, path_tilt_deg=args.path_tilt, duration_s=args.duration,
            candidates_markups=args.candidates_markups, candidates_on_body=args.candidates_on_body,
            candidates_region=_region(args.candidates_region), grid=parse_grid(args.grid) if args.grid else None,
            spacing_mm=args.spacing_mm, base_scene=args.base_scene, name=args.name,
        )
        with Progress("scene build", lines=1) as progress:  # a bar on a terminal; else its last line only
            result = build_scene(spec, progress)
    except (SceneInputError, ValueError, OSError) as error:
        print(f"incision_scene build: {error}", file=sys.stderr)
        return 2
    try:
        topics = _write(out, result, bag=not args.no_bag)
    except Exception as error:  # a disk full or unwritable, a message that cannot be encoded: one line, no scene
        print(f"incision_scene build: --out {out}: not written ({type(error).__name__}: {error}); it is as it was",
              file=sys.stderr)
        return 2
    _report(out, result)
    if topics is not None:
        print(f"wrote {out / 'scene_bag'}: {', '.join(topics)}")
    return 0


def _report(out: Path, result: BuildResult) -> None:
    """What was written and read: each file in which frame and why, the registration and its fixed space."""
    record = result.record
    print(f"wrote {out / 'scene.json'}: {len(result.scene.forbidden)} forbidden points, tumour rho "
          f"{result.scene.tumour_radius:.4f} m at {[round(float(x), 4) for x in result.scene.tumour_center]}, "
          f"{len(result.scene.path_poses)} path poses, {len(result.scene.candidates)} candidates")
    print(f"  registration: {record['registration']['source']}")
    named = [(e["name"], e) for e in record["forbidden"]] + [(k, record[k]) for k in ("tumour", "organ", "body")
                                                                if k in record]
    for name, entry in named:
        label = f":{entry['label']}" if entry["label"] else ""
        bound = entry["marching_cubes_error_bound_mm"]
        print(f"  {name} ({entry['file']}{label}, {entry['space']}: {entry['space_from']}): {entry['points']} "
              f"points, sampling error {entry['sampling_error_mm']:.3f} mm (marching cubes <= {bound:.3f} mm)")
    for key in ("path", "candidates"):  # markups state their coordinateSystem, a CSV is base-frame poses
        if "file" in record.get(key, {}):
            print(f"  {key}: {record[key]['file']}")
    for note in record["notes"]:
        print(f"  note: {note}")


#: What an earlier build may have left in a scene directory besides what this one writes (replaced, or removed).
_SCENE_EXTRAS = ("body.stl", "scene_bag")


def _write(out: Path, result: BuildResult, bag: bool) -> list[str] | None:
    """The scene directory, written into a temporary sibling of ``out`` and moved to ``out`` once complete (an
    earlier scene there is replaced only then: :func:`_install`); on any failure the sibling is removed and ``out``
    is as it was. Returns the scene bag's topics (None without a bag)."""
    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        record: dict[str, Any] = dict(result.record)
        if result.body is not None:
            import trimesh

            trimesh.Trimesh(*result.body, process=False).export(partial / "body.stl")
            record["body_mesh"] = "body.stl: robot base frame, metres"
        extra = {"sources": record, **({"body_mesh": "body.stl"} if result.body is not None else {})}
        write_scene(partial, result.scene, extra)
        written = None
        if bag:
            from ..ros.scene_bag import write_scene_bag

            written = write_scene_bag(partial / "scene_bag", result.scene, json.dumps({"name": result.scene.name}),
                                      candidates=True)
        _install(partial, out)
        return written
    finally:
        if partial.exists():
            shutil.rmtree(partial, ignore_errors=True)


def _install(partial: Path, out: Path) -> None:
    """Move the complete scene ``partial`` to ``out``: one rename when ``out`` is new. Into an existing directory
    entry by entry (renames on one file system): the entries it replaces are moved aside first, scene.json first
    (so the directory is never a complete-looking mix), the new ones moved in, scene.json last; any other file in
    ``out`` is left as it is. A failure puts the earlier entries back."""
    if not out.exists():
        partial.rename(out)
        return
    names = sorted({entry.name for entry in partial.iterdir()} | set(_SCENE_EXTRAS), key=lambda n: n != "scene.json")
    previous = Path(tempfile.mkdtemp(prefix=f".{out.name}.previous-", dir=out.parent))
    aside: list[str] = []
    try:
        for name in names:
            if (out / name).exists():
                (out / name).rename(previous / name)
                aside.append(name)
        for name in reversed(names):  # scene.json last
            if (partial / name).exists():
                (partial / name).rename(out / name)
    except OSError:
        for name in aside:  # the earlier scene back, as it was
            if (out / name).is_dir():
                shutil.rmtree(out / name)
            elif (out / name).exists():
                (out / name).unlink()
            (previous / name).rename(out / name)
        previous.rmdir()  # empty now; if a restore failed, the earlier entries stay there, not deleted
        raise
    shutil.rmtree(previous, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
