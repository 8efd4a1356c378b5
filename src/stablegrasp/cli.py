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

    points = load_cloud(cloud).points
    predictor = Predictor.load(model)
    with about(cloud):
        grasps = predictor.predict(points, top=top, refine=refine)
    if plot is not None:
        from stablegrasp.plots.common import save_figure
        from stablegrasp.plots.predictor import draw_grasps

        try:
            save_figure(draw_grasps(points, grasps, title=cloud.name), plot)
        except OSError as exc:
            raise InputError(plot, f"cannot write the plot: {exc.strerror or exc}") from None
    lines = [f"{'#':>2} {'S':>7} {'score':>6} {'width mm':>8} {'angle deg':>9}  c1 (m)  c2 (m)"]
    lines += [f"{i:>2} {g.stability:7.3f} {g.score:6.3f} {g.width * 1e3:8.1f} {np.degrees(g.theta):9.1f}  "
              f"{np.array2string(np.asarray(g.c1), precision=4)}  "
              f"{np.array2string(np.asarray(g.c2), precision=4)}"
              for i, g in enumerate(grasps, start=1)]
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

    MESH and grasp share one frame, in metres, z up; both are moved vertically together so that
    the mesh rests on the table (z = 0), and the JSON reports that shift as table_shift."""
    from stablegrasp.params import load_params
    from stablegrasp.sim.critical_mass import critical_mass as bisect_mass
    from stablegrasp.sim.inputs import check_grasp_on_mesh, load_grasp, load_mesh, rest_on_table
    from stablegrasp.sim.scene import SimConfig, SimObject

    shape = load_mesh(mesh)
    the_grasp = load_grasp(grasp)
    check_grasp_on_mesh(shape, the_grasp, mesh, grasp)
    shape, the_grasp, shift = rest_on_table(shape, the_grasp)
    params = load_params()
    if mass is not None and not (mass > 0 and mass < float("inf")):
        raise InputError("--mass", f"must be a positive number of kg, got {mass}")
    object_mass = float(mass) if mass is not None else float(shape.volume * params["generate"]["density"])
    result = bisect_mass(SimObject.from_mesh(shape, object_mass), the_grasp,
                         SimConfig.from_params(params)).translated([0.0, 0.0, -shift])
    payload = {**result.to_json(), "object_mass": object_mass, "table_shift": shift}
    held = "yes" if result.held else ("no (infeasible for the Panda)" if not result.feasible else "no")
    gave_way = f"; a heavier ball made it {result.failure}" if result.failure else ""
    moved = f"; mesh and grasp moved {shift * 1000:+.1f} mm in z to rest on the table" if shift else ""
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
