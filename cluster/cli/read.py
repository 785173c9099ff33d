"""The verbs of `rafting-cluster` that read a run, running or finished:
`plot`, `events`, `check` and `summary` (the run is their positional RUN,
--run-dir, or runs/latest).  Nothing here needs a supervisor.
"""

from __future__ import annotations

import json
from pathlib import Path

from cluster.cli.control import CliError, Failed
from cluster.cli.finish import summary_line
from cluster.cli.verbs import Verbs
from cluster.record.run import Run


def _reader_run(args) -> Run:
    """The run of a reading verb: its positional RUN or --run-dir (not two different ones)."""
    if args.run is not None and args.run_dir is not None and Path(args.run).resolve() != Path(args.run_dir).resolve():
        raise CliError(f"two run directories given: {args.run} and --run-dir {args.run_dir}")
    return Run.load(args.run if args.run is not None else args.run_dir)


def cmd_plot(args) -> int:
    from cluster.record import plots

    run = _reader_run(args)
    written = plots.draw_all(run) or []
    if not written:
        raise Failed(f"{run.path} has no frames to plot yet")
    if args.animate:
        from cluster.record import animate

        written += animate.write(run)
    for path in written:
        print(path)
    return 0


def cmd_events(args) -> int:
    from cluster.record import report

    run = _reader_run(args)
    events = report.merge_events(run)
    if args.json:
        origin = events[0].wall_time if events else 0.0
        rows = [dict(zip(report.EVENT_FIELDS, e.row(origin))) for e in events
                if report.shown(e, args.all, args.raft)]
        print(json.dumps([_typed(r) for r in rows], indent=1))
    else:
        print(report.events_table(run, latex=args.latex, everything=args.all, raft=args.raft), end="")
    return 0


def _typed(row: dict) -> dict:
    out = {}
    for k, v in row.items():
        if v == "":
            out[k] = None
        elif k in ("time_s", "wall_time"):
            out[k] = float(v)
        elif k in ("frame", "node", "term"):
            out[k] = int(v)
        else:
            out[k] = v
    return out


def cmd_check(args) -> int:
    from cluster.record import check

    run = _reader_run(args)
    verdicts = check.check(run)
    if args.json:
        print(json.dumps(check.as_json(run, verdicts), indent=1))
    else:
        print(check.format_verdict(verdicts), end="")
    return 0 if check.passed(verdicts) else 1


def cmd_summary(args) -> int:
    from cluster.record import report

    run = _reader_run(args)
    data = report.summary(run, write=False) if not run.summary_file.exists() else json.loads(run.summary_file.read_text())
    if args.json:
        print(json.dumps(report.finite(data), indent=1))
        return 0
    print(f"run {data.get('run')}: {summary_line(data)}")
    for key in ("agents", "polygon_order", "final_max_error", "failover_median_s", "commit_latency_ms",
                "frames_per_second", "disagreements"):
        value = data.get(key)
        if isinstance(value, dict):
            value = ", ".join(f"{k} {_fmt(v)}" for k, v in value.items() if not isinstance(v, dict)) or "-"
        print(f"  {key:<20} {_fmt(value)}")
    return 0


def _fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def add_verbs(verbs: Verbs) -> None:
    for name, func, text in (("plot", cmd_plot, "(re)draw the figures of a run"),
                             ("events", cmd_events, "print a run's event table, like the paper's Table III"),
                             ("check", cmd_check, "verdict on the safety and consistency of a finished run"),
                             ("summary", cmd_summary, "what a run showed: convergence, elections, failovers, "
                                                      "latency (summary.json)")):
        reader = verbs.add(name, func, text)
        reader.add_argument("run", type=Path, nargs="?", default=None, metavar="RUN",
                            help="the run directory (or --run-dir; default: runs/latest)")
        if name == "events":
            reader.add_argument("--all", action="store_true", help="every row: also the routine ones (up, start, "
                                "stop, first-append, first-frame, last-frame) and Raft's own (as --raft)")
            reader.add_argument("--raft", action="store_true", help="also what the nodes' Raft cores observed: votes "
                                "granted and refused, pre-vote rounds, lost elections, rejected appends, truncations")
            reader.add_argument("--latex", action="store_true", help="print a LaTeX table")
        if name in ("events", "check", "summary"):
            reader.add_argument("--json", action="store_true", help="print JSON")
        if name == "plot":
            reader.add_argument("--animate", action="store_true",
                                help="also figures/formation.gif (and .mp4 where ffmpeg is installed)")
