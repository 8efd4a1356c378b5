"""Stage ``report``: every stage's metrics and figures in ``reports/report.md``."""

from stablegrasp.params import REPO_ROOT, load_params
from stablegrasp.report import build_report

if __name__ == "__main__":
    build_report(REPO_ROOT / "reports/metrics", REPO_ROOT / "reports/figures", load_params(),
                 REPO_ROOT / "reports/report.md", REPO_ROOT / "reports/metrics.json",
                 REPO_ROOT / "reports/ablations.json")
