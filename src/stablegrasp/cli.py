"""The ``stablegrasp`` command line: one program, one sub-command per task.

Heavy libraries (torch, open3d, pybullet) are imported inside each command, so ``--help`` and the
error paths stay fast. Bad input of any kind ends in one line on stderr naming the file and the
problem, a non-zero exit code, and nothing on stdout.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
from pathlib import Path
from typing import Optional

import typer

from stablegrasp.errors import EXIT_BAD_INPUT, EXIT_OUT_OF_MEMORY, InputError, about, out_of_memory

#: The exit code of a command stopped by Ctrl-C (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130

#: Past this many points, open3d's orientation of estimated normals takes minutes (a spanning
#: tree of their planes: about 5 s for 20 000 points of a cylinder, over two minutes for 100 000).
SLOW_NORMALS = 20_000

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
    help="Stable two-finger grasps from point clouds.",
)


def _emit(payload: dict, as_json: bool, text: str) -> None:
    """Print the answer. A reader that has gone (``| head``) ends the command quietly; a
    standard output that cannot take it (a full disk, /dev/full) is one line, exit 2."""
    try:
        typer.echo(json.dumps(payload, indent=2) if as_json else text)
    except OSError as exc:
        # What is left in the buffer would fail again, with a traceback, when Python exits.
        with contextlib.suppress(OSError, ValueError):  # no descriptor: a test's captured stdout
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        if isinstance(exc, BrokenPipeError):
            return
        raise InputError("standard output", f"cannot write the answer: "
                                            f"{exc.strerror or exc}") from None


def _plot_target(plot: Path) -> Path:
    """The file ``--plot`` writes: ``plot``, or the file a link there points to. Refused before
    any work if it does not end in ``.png`` (so it is never the cloud or a model), is there
    but is no regular file (a folder, a device such as /dev/null) or is read-only, if a
    folder on its way is a file (missing folders are made), or if the path cannot be followed
    (a loop of links, a name too long for the file system)."""
    if plot.suffix.lower() != ".png":
        raise InputError(plot, "--plot writes a PNG: give a file name that ends in .png")
    try:
        target = plot.resolve()
        if target.exists() and not target.is_file():
            raise InputError(plot, "is there and is not a regular file; --plot does not replace it")
        if target.exists() and not target.stat().st_mode & 0o222:
            raise InputError(plot, "is there and read-only; --plot does not replace it")
        folder = next(parent for parent in target.parents if parent.exists())
    except (OSError, RuntimeError) as exc:  # RuntimeError: Path.resolve's loop of links
        raise InputError(plot, f"cannot write the plot: {getattr(exc, 'strerror', None) or exc}"
                         ) from None
    if not folder.is_dir():
        raise InputError(plot, f"cannot write the plot: {folder} is a file, not a folder")
    return target


def _of_its(count: int, distinct: int, rows: int) -> str:
    """"3 of its 300 points", or "distinct points" where the cloud's ``rows`` repeat some."""
    return f"{count} of its {distinct} {'points' if distinct == rows else 'distinct points'}"


def _plane(table) -> dict:
    """A found ``loader.TablePlane``'s plane as the JSON gives it, to crop by."""
    return {"normal": table.normal.tolist(), "offset": table.offset, "tolerance": table.tolerance}


def _cloud_warnings(points, cropped: bool = False) -> list[dict]:
    """What a command says of a cloud's points ``(n, 3)`` besides its answer, each warning a
    dict with its ``kind``, its figures and a one-line ``message``: points that lie apart from
    the rest (``stray_points``), and a plane that reaches far beyond the rest (``table_plane``:
    a table or floor; ``cropped``: a second one, the cloud already cropped at one by
    ``--crop-table``). Both are taken as the object's, which a stray return or a table is not."""
    from stablegrasp.loader import STRAY_FACTOR, plane_words, stray_points, table_plane

    warnings = []
    strays = stray_points(points)
    count = len(strays.rows)
    if count:
        one = count == 1
        warnings.append({
            "kind": "points_apart", "points": count, "distinct": strays.distinct,
            "link": strays.link,
            "message": f"{_of_its(count, strays.distinct, len(points))} "
                       f"{'lies' if one else 'lie'} apart from the rest (over "
                       f"{strays.link * 1000:.1f} mm from them, {STRAY_FACTOR:g} times their "
                       f"usual spacing); {'it counts' if one else 'they count'} in the object's "
                       f"hull, mass and grasps: remove {'it if it is' if one else 'them if they are'}"
                       f" noise"})
    table = table_plane(points)
    if len(table.rows):
        second, once = (("second ", "; --crop-table crops one, the plane that reaches "
                                    "furthest: crop this one yourself") if cropped else ("", ""))
        warnings.append({
            "kind": "table_plane", "points": len(table.rows), "distinct": table.distinct,
            "reach": table.reach, **_plane(table),
            "message": f"{_of_its(len(table.rows), table.distinct, len(points))} lie in one "
                       f"plane that reaches {table.reach:.1f} times as far as the rest (a "
                       f"{second}table or floor the scan took in?); they count in the object's "
                       f"hull, mass and grasps: crop them if they are not the object's "
                       f"({plane_words(table)}{once})"})
    return warnings


#: ``--crop-table``'s help, the same for both commands that take a cloud.
CROP_HELP = ("Leave out a table or floor the scan took in (the plane the table warning names) "
             "and what lies beyond it, before the answer.")


def _crop(data, crop_table: bool):
    """``(cloud, crop)``: ``data`` (a ``loader.Cloud``) as the command takes it, cropped at its
    table with ``--crop-table`` (``loader.cropped_at_table``), and what the JSON says of that
    (``table_crop``): None without the option; the count of points left out, the count of
    those kept that lie apart from the largest group of them (``TablePlane.apart``), the plane
    and the crop's band (``TablePlane.band``), or 0 and nulls where no table was found."""
    if not crop_table:
        return data, None
    from stablegrasp.loader import cropped_at_table, plane_words

    cropped, table, apart = cropped_at_table(data)
    if not len(table.rows):
        return cropped, {"points": 0, "apart": 0, "normal": None, "offset": None,
                         "tolerance": None, "band": None,
                         "message": "--crop-table found no table or floor to crop; the cloud "
                                    "is taken whole"}
    gone = len(data) - len(cropped)
    pieces = (f"; {apart} of the points kept lie apart from the largest group of them along the "
              "table (a mat or a second object on it, taken as the object's? crop it yourself)"
              if apart else "")
    return cropped, {
        "points": gone, "apart": apart, **_plane(table), "band": table.band,
        "message": f"cropped at its table or floor: {gone} of its {len(data)} points left out, "
                   f"those within {table.band * 1000:.1f} mm of {plane_words(table)}, or "
                   f"beyond it, and those off it that are apart from the object{pieces}"}


def _say(cloud: Path, warnings: list[dict], crop: dict | None = None) -> None:
    """Print what ``--crop-table`` did (``crop``, :func:`_crop`), then each of ``warnings``
    (``_cloud_warnings``) on stderr, naming ``cloud``. Called once the answer is out, so that an
    error comes alone."""
    for said in ([] if crop is None else [crop]) + warnings:
        typer.echo(f"stablegrasp: {cloud}: {said['message']}", err=True)


@app.command()
def label(
    cloud: Path = typer.Argument(..., help="A cloud: .npy (3xn, nx3, 6xn, nx6), .ply or .pcd."),
    top: int = typer.Option(5, "--top", min=1, help="How many pairs to print."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    crop_table: bool = typer.Option(False, "--crop-table", help=CROP_HELP),
) -> None:
    """Analytic stability S of every keypoint pair of CLOUD; print the best TOP pairs."""
    from stablegrasp.labelling import label_user_cloud
    from stablegrasp.loader import load_cloud
    from stablegrasp.params import load_params

    params = load_params()
    data, crop = _crop(load_cloud(cloud), crop_table)
    if data.normals is None:
        slow = (f": {len(data.points)} points may take minutes; pass normals to skip it"
                if len(data.points) > SLOW_NORMALS else "")
        typer.echo(f"stablegrasp: {cloud} has no normals; estimating them (open3d){slow}", err=True)
    result = label_user_cloud(data.points, data.normals, params, cloud, top)
    lines = [f"{cloud}: {result['points']} points, {result['keypoints']} keypoints, "
             f"mass {result['mass']:.3f} kg, {result['pairs_holding']} pairs hold",
             f"{'rank':>4} {'i':>3} {'j':>3} {'S':>10} {'epsilon':>8} {'fc':>3} {'width mm':>8}  "
             f"{'p1 (m)':<26} {'n1':<22} {'p2 (m)':<26} {'n2':<22}"]
    fmt = "({:+.4f}, {:+.4f}, {:+.4f})".format
    fmt_n = "({:+.2f}, {:+.2f}, {:+.2f})".format
    for rank, pair in enumerate(result["pairs"], 1):
        i, j = pair["keypoints"]
        S = f"{'' if pair['exact'] else '~'}{pair['S']:.3f}"
        lines.append(f"{rank:>4} {i:>3} {j:>3} {S:>10} {pair['epsilon']:>8.4f} "
                     f"{'yes' if pair['force_closure'] else 'no':>3} {pair['width'] * 1000:>8.1f}  "
                     f"{fmt(*pair['p1']):<26} "
                     f"{fmt_n(*pair['n1']):<22} {fmt(*pair['p2']):<26} {fmt_n(*pair['n2']):<22}")
    if not all(pair["exact"] for pair in result["pairs"]):
        lines.append("~: S on a prefix of the direction set only (the traversal refines the "
                     "pairs that lead)")
    warnings = _cloud_warnings(data.points, crop is not None and crop["points"] > 0)
    _emit({**result, "warnings": warnings, "table_crop": crop}, as_json, "\n".join(lines))
    _say(cloud, warnings, crop)


@app.command()
def predict(
    cloud: Path = typer.Argument(..., help="A cloud: .npy (3xn, nx3, 6xn, nx6), .ply or .pcd."),
    model: Optional[Path] = typer.Option(None, "--model", help="A trained model (default: this checkout's)."),
    top: int = typer.Option(5, "--top", min=1, help="How many grasps to print."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Draw the cloud and grasps to this PNG."),
    refine: Optional[bool] = typer.Option(None, "--refine/--no-refine",
                                          help="Check the network's candidates by analytic S "
                                               "(default: params.yaml's predict.refine)."),
    crop_table: bool = typer.Option(False, "--crop-table", help=CROP_HELP),
) -> None:
    """Grasps predicted by the trained L2G network for CLOUD (metres), best first."""
    import numpy as np

    from stablegrasp.inference import Predictor
    from stablegrasp.loader import load_cloud

    target = None if plot is None else _plot_target(plot)
    data, crop = _crop(load_cloud(cloud, keep_normals=False), crop_table)
    points = data.points  # the network reads only the points
    predictor = Predictor.load(model)
    with about(cloud):
        grasps = predictor.predict(points, top=top, refine=refine)
    if plot is not None:
        from stablegrasp.plots.common import save_figure
        from stablegrasp.plots.predictor import draw_grasps

        try:
            title = os.fsencode(cloud.name).decode("utf-8", "replace")  # any bytes a name holds
            save_figure(draw_grasps(points, grasps, title=title), target)
        except OSError as exc:
            raise InputError(plot, f"cannot write the plot: {exc.strerror or exc}") from None
    lines = [f"{'#':>2} {'S':>7} {'score':>6} {'width mm':>8} {'angle deg':>9}  c1 (m)  c2 (m)"]
    lines += [f"{i:>2} {g.stability:7.3f} {g.score:6.3f} {g.width * 1e3:8.1f} {np.degrees(g.theta):9.1f}  "
              f"{np.array2string(np.asarray(g.c1), precision=4)}  "
              f"{np.array2string(np.asarray(g.c2), precision=4)}"
              for i, g in enumerate(grasps, start=1)]
    if not grasps:
        typer.echo(f"stablegrasp: no grasp found on {cloud}", err=True)
    elif all(g.stability == 0 for g in grasps):  # checked (NaN: not) and none holds
        typer.echo(f"stablegrasp: none of the grasps found on {cloud} holds the object by S "
                   "(every S is 0)", err=True)
    warnings = _cloud_warnings(points, crop is not None and crop["points"] > 0)
    _emit({"grasps": [g.to_json() for g in grasps], "warnings": warnings, "table_crop": crop},
          as_json, "\n".join(lines))
    _say(cloud, warnings, crop)


@app.command("critical-mass")
def critical_mass(
    mesh: Path = typer.Argument(..., help="A mesh file trimesh reads (.obj, .stl, .ply, ...)."),
    grasp: Path = typer.Option(..., "--grasp", help="One grasp as JSON (at least c1, c2, angle), "
                               "or predict's --json output (its top grasp)."),
    mass: Optional[float] = typer.Option(None, "--mass", help="Object mass in kg (default: from the mesh and density)."),
    repeats: int = typer.Option(1, "--repeats", min=1, help="Bisect this many times, the grasp "
                                "as given and then with its contacts moved by --jitter-um, and "
                                "report the median run with every run's critical mass."),
    jitter_um: Optional[float] = typer.Option(None, "--jitter-um", help="How far each contact "
                                              "moves, in micrometres, in the runs after the first "
                                              "(--repeats; default: simulate.jitter_um)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Critical ball mass of one grasp on MESH, in pybullet with a Franka Panda.

    MESH and grasp share one frame, in metres, z up; both are moved together so that the mesh
    stands on the table at the origin (lowest point at z = 0, the middle of its horizontal
    extent at x = y = 0), and the JSON reports that shift as table_shift (x, y, z). Flat pads
    touch where they meet the object, not necessarily at c1 and c2: how far from them (m) is
    pad_offsets, and the text says it in mm. A grasp the Panda cannot execute at its angle is
    not held; feasible_angle is then the first of simulate.approach_angles' fan at which it can
    (null: none, as for contacts further apart than the hand opens).

    The answer is deterministic but moves with a nanometre of the contacts, often by a bisection
    step or two: --repeats 5 bisects four more times with the contacts moved by a micrometre
    (seeded from base.seed) and reports the median run, its spread as critical_masses, as the
    simulate stage does for its grasps with simulate.repeats."""
    import numpy as np

    from stablegrasp.grasp import approach_angles
    from stablegrasp.params import RULES, check_value, load_params, rng
    from stablegrasp.shapes import HAND_OPENING
    from stablegrasp.sim.critical_mass import median_run, repeated_critical_masses
    from stablegrasp.sim.experiments import repeat_jitter, stage_counts
    from stablegrasp.sim.inputs import (check_grasp_on_mesh, load_grasp, load_mesh, object_mass,
                                        place_on_table)
    from stablegrasp.sim.scene import SimConfig, SimObject, silenced
    from stablegrasp.sim.trial import choose_approach

    with silenced(2):  # pybullet's import prints its build time on stderr
        import pybullet  # noqa: F401
    if jitter_um is not None:  # the bounds of simulate.jitter_um
        check_value("--jitter-um", jitter_um, RULES["simulate.jitter_um"], "critical-mass")
        if repeats == 1:  # it would change nothing: the first run takes the grasp as given
            raise InputError("critical-mass", "--jitter-um moves the contacts in the runs after "
                                              "the first: give --repeats 2 or more with it")
    shape = load_mesh(mesh)
    the_grasp = load_grasp(grasp)
    check_grasp_on_mesh(shape, the_grasp, mesh, grasp)
    c1, c2 = the_grasp.c1, the_grasp.c2  # as given, before the move onto the table
    shape, the_grasp, shift = place_on_table(shape, the_grasp)
    params = load_params()
    weight = object_mass(mass, shape, params["generate"]["density"], mesh)
    with about(mesh):
        body = SimObject.from_mesh(shape, weight)
    config = SimConfig.from_params(params)
    jitter = repeat_jitter(params.get("simulate") or {}, jitter_um)  # m
    runs = repeated_critical_masses(body, the_grasp, config, repeats, jitter,
                                    rng(int(params["base"]["seed"]), "critical-mass", "repeats"))
    masses = [run.critical_mass for run in runs]
    result = runs[median_run(masses)].translated(-shift)
    payload = {**result.to_json(), "object_mass": weight, "table_shift": shift.tolist()}
    spread = ""
    if repeats > 1:
        payload.update(critical_masses=masses, jitter=jitter)
        spread = (f", the median of {repeats} runs ({min(masses):.3f} to {max(masses):.3f} kg; "
                  f"the contacts moved by {jitter * 1e6:g} um in all but the first)")
    held = "yes" if result.held else "no"
    if not result.feasible and the_grasp.width > HAND_OPENING:  # no angle can help
        payload["feasible_angle"] = None
        held += (f" (infeasible for the Panda: the contacts are {the_grasp.width * 1000:.1f} mm "
                 f"apart, and the hand opens {HAND_OPENING * 1000:.0f} mm)")
    elif not result.feasible:
        fan = approach_angles(stage_counts(params.get("simulate") or {})["approach_angles"])
        theta = choose_approach(body, the_grasp.c1, the_grasp.c2, [float(a) for a in fan], config)
        payload["feasible_angle"] = theta
        held += (f" (infeasible for the Panda at any of {len(fan)} angles from 0 to pi)"
                 if theta is None else
                 f" (infeasible for the Panda; feasible at angle {theta:.4f}, "
                 f"{np.degrees(theta):.0f} deg: pass that angle)")
    notes = f"; a heavier ball made it {result.failure}" if result.failure else ""
    if result.held and not result.impacted:  # every ball takes the first one's path
        notes += "; the ball never touched the object" + (
            "" if result.failure else ", so this is only the top of simulate.mass_bounds")
    offsets = result.pad_offsets(c1, c2)  # flat pads touch where they meet it, not at c1, c2
    if offsets is not None:
        payload["pad_offsets"] = offsets
        notes += "; the pads touched {:.1f} and {:.1f} mm from c1 and c2".format(
            *(1000 * d for d in offsets))
    millimetres = np.round(shift * 1000.0, 1) + 0.0  # + 0.0: no "-0.0"
    moved = (f"; mesh and grasp moved ({', '.join(f'{v:+.1f}' for v in millimetres)}) mm to "
             "stand on the table at the origin" if np.any(millimetres) else "")
    _emit(payload, as_json, f"critical mass: {result.critical_mass:.3f} kg{spread} "
                            f"(held before the ball: {held}{notes}){moved}")


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app, turning bad input into one line on stderr and exit code 2."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if sys.stdout is None:  # started with file descriptor 1 closed: the answer would be lost
        print("stablegrasp: error: standard output is closed; nowhere to print the answer",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        # Without standalone mode, Typer hands back the exit code of an interrupt (130) as the
        # return value, where a command's own return value (None) would be.
        code = app(args=argv, standalone_mode=False)
    except KeyboardInterrupt:
        code = EXIT_INTERRUPTED
    except InputError as err:
        print(f"stablegrasp: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except MemoryError as err:
        print(f"stablegrasp: error: {out_of_memory(err)}", file=sys.stderr)
        return EXIT_OUT_OF_MEMORY
    except (typer.Exit, SystemExit) as exc:
        code = getattr(exc, "exit_code", getattr(exc, "code", 0))
        return int(code or 0)
    except typer.Abort:
        print("stablegrasp: aborted", file=sys.stderr)
        return 1
    except typer.TyperException as exc:  # usage errors carry their own one-line message
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        print(f"stablegrasp: error: {' '.join(message.split())}", file=sys.stderr)
        return int(getattr(exc, "exit_code", EXIT_BAD_INPUT))
    if code == EXIT_INTERRUPTED:
        print("stablegrasp: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return int(code) if isinstance(code, int) else 0


if __name__ == "__main__":
    sys.exit(main())
