"""The ``stablegrasp`` command line: one program, one sub-command per task.

Heavy libraries (torch, open3d, pybullet) are imported inside each command, so ``--help`` and the
error paths stay fast. Bad input of any kind ends in one line on stderr naming the file and the
problem, a non-zero exit code, and nothing on stdout.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Optional

import typer

from stablegrasp.errors import EXIT_BAD_INPUT, InputError, about

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Stable two-finger grasps from point clouds.",
)


def _emit(payload: dict, as_json: bool, text: str) -> None:
    typer.echo(json.dumps(payload, indent=2) if as_json else text)


def _plot_target(plot: Path) -> Path:
    """The file ``--plot`` writes: ``plot``, or the file a link there points to. Refused before
    any work if it does not end in ``.png`` (so it is never the cloud or a model) or is there
    but is no regular file (a folder, a device such as /dev/null)."""
    if plot.suffix.lower() != ".png":
        raise InputError(plot, "--plot writes a PNG: give a file name that ends in .png")
    target = plot.resolve()
    if target.exists() and not target.is_file():
        raise InputError(plot, "is there and is not a regular file; --plot does not replace it")
    return target


@app.command()
def label(
    cloud: Path = typer.Argument(..., help="A cloud: .npy (3xn, nx3, 6xn, nx6), .ply or .pcd."),
    top: int = typer.Option(5, "--top", min=1, help="How many pairs to print."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Analytic stability S of every keypoint pair of CLOUD; print the best TOP pairs."""
    from stablegrasp.labelling import label_user_cloud
    from stablegrasp.loader import load_cloud
    from stablegrasp.params import load_params

    params = load_params()
    data = load_cloud(cloud)
    normals = data.normals
    if normals is None:
        from stablegrasp.sensing import estimate_normals

        typer.echo(f"stablegrasp: {cloud} has no normals; estimating them (open3d)", err=True)
        with about(cloud):
            normals = estimate_normals(data.points)
    result = label_user_cloud(data.points, normals, params, cloud, top)
    lines = [f"{cloud}: {result['points']} points, {result['keypoints']} keypoints, "
             f"mass {result['mass']:.3f} kg, {result['pairs_holding']} pairs hold",
             f"{'rank':>4} {'i':>3} {'j':>3} {'S':>9} {'epsilon':>8} {'fc':>3}  "
             f"{'p1 (m)':<26} {'n1':<22} {'p2 (m)':<26} {'n2':<22}"]
    fmt = "({:+.4f}, {:+.4f}, {:+.4f})".format
    fmt_n = "({:+.2f}, {:+.2f}, {:+.2f})".format
    for rank, pair in enumerate(result["pairs"], 1):
        i, j = pair["keypoints"]
        lines.append(f"{rank:>4} {i:>3} {j:>3} {pair['S']:>9.3f} {pair['epsilon']:>8.4f} "
                     f"{'yes' if pair['force_closure'] else 'no':>3}  {fmt(*pair['p1']):<26} "
                     f"{fmt_n(*pair['n1']):<22} {fmt(*pair['p2']):<26} {fmt_n(*pair['n2']):<22}")
    _emit(result, as_json, "\n".join(lines))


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
) -> None:
    """Grasps predicted by the trained L2G network for CLOUD (metres), best first."""
    import numpy as np

    from stablegrasp.inference import Predictor
    from stablegrasp.loader import load_cloud

    target = None if plot is None else _plot_target(plot)
    points = load_cloud(cloud).points
    predictor = Predictor.load(model)
    with about(cloud):
        grasps = predictor.predict(points, top=top, refine=refine)
    if plot is not None:
        from stablegrasp.plots.common import save_figure
        from stablegrasp.plots.predictor import draw_grasps

        try:
            save_figure(draw_grasps(points, grasps, title=cloud.name), target)
        except OSError as exc:
            raise InputError(plot, f"cannot write the plot: {exc.strerror or exc}") from None
    lines = [f"{'#':>2} {'S':>7} {'score':>6} {'width mm':>8} {'angle deg':>9}  c1 (m)  c2 (m)"]
    lines += [f"{i:>2} {g.stability:7.3f} {g.score:6.3f} {g.width * 1e3:8.1f} {np.degrees(g.theta):9.1f}  "
              f"{np.array2string(np.asarray(g.c1), precision=4)}  "
              f"{np.array2string(np.asarray(g.c2), precision=4)}"
              for i, g in enumerate(grasps, start=1)]
    if not grasps:
        typer.echo(f"stablegrasp: no grasp found on {cloud}", err=True)
    _emit({"grasps": [g.to_json() for g in grasps]}, as_json, "\n".join(lines))


@app.command("critical-mass")
def critical_mass(
    mesh: Path = typer.Argument(..., help="A mesh file trimesh reads (.obj, .stl, .ply, ...)."),
    grasp: Path = typer.Option(..., "--grasp", help="One grasp as JSON (at least c1, c2, angle), "
                               "or predict's --json output (its top grasp)."),
    mass: Optional[float] = typer.Option(None, "--mass", help="Object mass in kg (default: from the mesh and density)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Critical ball mass of one grasp on MESH, in pybullet with a Franka Panda.

    MESH and grasp share one frame, in metres, z up; both are moved together so that the mesh
    stands on the table at the origin (lowest point at z = 0, the middle of its horizontal
    extent at x = y = 0), and the JSON reports that shift as table_shift (x, y, z)."""
    import numpy as np

    from stablegrasp.params import load_params
    from stablegrasp.sim.critical_mass import critical_mass as bisect_mass
    from stablegrasp.sim.inputs import (check_grasp_on_mesh, load_grasp, load_mesh, object_mass,
                                        place_on_table)
    from stablegrasp.sim.scene import SimConfig, SimObject, silenced

    with silenced(2):  # pybullet's import prints its build time on stderr
        import pybullet  # noqa: F401
    shape = load_mesh(mesh)
    the_grasp = load_grasp(grasp)
    check_grasp_on_mesh(shape, the_grasp, mesh, grasp)
    shape, the_grasp, shift = place_on_table(shape, the_grasp)
    params = load_params()
    weight = object_mass(mass, shape, params["generate"]["density"], mesh)
    result = bisect_mass(SimObject.from_mesh(shape, weight), the_grasp,
                         SimConfig.from_params(params)).translated(-shift)
    payload = {**result.to_json(), "object_mass": weight, "table_shift": shift.tolist()}
    held = "yes" if result.held else ("no (infeasible for the Panda)" if not result.feasible else "no")
    gave_way = f"; a heavier ball made it {result.failure}" if result.failure else ""
    if result.held and not result.impacted:  # every ball takes the first one's path
        gave_way += "; the ball never touched the object" + (
            "" if result.failure else ", so this is only the top of simulate.mass_bounds")
    millimetres = np.round(shift * 1000.0, 1) + 0.0  # + 0.0: no "-0.0"
    moved = (f"; mesh and grasp moved ({', '.join(f'{v:+.1f}' for v in millimetres)}) mm to "
             "stand on the table at the origin" if np.any(millimetres) else "")
    _emit(payload, as_json, f"critical mass: {result.critical_mass:.3f} kg "
                            f"(held before the ball: {held}{gave_way}){moved}")


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app, turning bad input into one line on stderr and exit code 2."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        app(args=argv, standalone_mode=False)
    except InputError as err:
        print(f"stablegrasp: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
