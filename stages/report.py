"""Stage ``report``: every stage's metrics and figures in ``reports/report.md``."""

from stablegrasp.errors import run_stage
from stablegrasp.params import REPO_ROOT, load_params
from stablegrasp.report import build_report


def main() -> None:
    build_report(REPO_ROOT / "reports/metrics", REPO_ROOT / "reports/figures", load_params(),
                 REPO_ROOT / "reports/report.md", REPO_ROOT / "reports/metrics.json",
                 REPO_ROOT / "reports/ablations.json")


if __name__ == "__main__":
    run_stage(main)
