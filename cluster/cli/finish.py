"""How a run ends on the command line: the nodes' files merged into the
run's, the summary and the figures written (cluster/record/), and one line
that says what the run showed.  `up`, `run`, the detached supervisor and a
`down` that finds the supervisor gone all end here."""

from __future__ import annotations

import logging

from cluster.record.run import Run
from cluster.rundir import RunDir

log = logging.getLogger("rafting-cluster")


def finish_run(run: RunDir, quiet: bool = False) -> dict:
    """Merge the nodes' files into the run's, summarize, draw."""
    run = Run.of(run)  # read once, for all of them
    summary: dict = {}
    try:
        from cluster.record import report

        summary = report.finish(run)
    except Exception as exc:  # a report must not hide the run's outcome
        log.error("writing the run's report failed: %s: %s", type(exc).__name__, exc)
    try:
        from cluster.record import plots

        plots.draw_all(run)
    except Exception as exc:
        log.error("drawing the figures failed: %s: %s", type(exc).__name__, exc)
    if not quiet:
        print(f"run directory: {run.path}")
        if summary:
            print("summary: " + summary_line(summary))
    return summary


def summary_line(summary: dict) -> str:
    """converged at frame 38 (max error 0.0012), 61 frames, 1 election -- no Python None in sight."""
    if summary.get("converged"):
        conv = f"converged at frame {summary.get('frame_of_convergence')}"
    else:
        err = summary.get("final_max_error")
        conv = "not converged" + (f" (max error {err:.3g})" if isinstance(err, (int, float)) else "")
    n = summary.get("elections", 0)
    return f"{conv}, {summary.get('frames', 0)} frames, {n} election{'' if n == 1 else 's'}"
