#!/usr/bin/env python3
"""Every benchmark in one run, and BENCHMARKS.md rewritten from what it measured.

    python scripts/bench_all.py [--quick | --smoke] [--skip-scale] [--skip-peer]
                                [--out BENCHMARKS.md] [--results benchmarks] [--note TEXT]
    python scripts/bench_all.py --render-only [--results benchmarks] [--out BENCHMARKS.md]

Runs, one after the other, each as its own process (so its command line is
the one printed in BENCHMARKS.md and every process it starts is its own to
stop):

  scripts/bench_restart.py    our failover, SIGKILL and SIGSTOP of the leader
  scripts/bench_pysyncobj.py  PySyncObj's failover, commit latency, throughput
  scripts/bench_commit.py     our commit latency (fsync always, never), throughput
  scripts/bench_scale.py      the scale table and its PNG

Each writes its figures as JSON into --results (default benchmarks/), with
its console output beside it (NAME.log); BENCHMARKS.md is then written from
those files only (--render-only writes it again without measuring).  The full
run takes about 10-15 minutes on 2 cores; --quick shortens every part (a few
minutes), --smoke is the smallest run that exercises every script (the test
suite's, tests/scripts/test_bench_scripts.py).  No figure is typed in: every
number in BENCHMARKS.md comes from this run, except the etcd references,
which say where they come from.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from bench_render import PROPOSERS, SCRIPTS, render
from benchlib import ROOT, command_line, exit_with, interruptible, machine, pid_alive

MODES = {
    #            failover trials, our sequential count, peer unbatched / batched count, throughput s,
    #            proposals in flight per proposer (the same for both systems), scale sizes, scale frames,
    #            fsync policies of bench_commit
    "full": dict(trials=30, count=1000, peer_count=500, peer_batched=100, seconds=10.0, window=256,
                 sizes=[5, 25, 50, 100, 150, 200, 300], frames=300, fsync=["always", "never"], links=(300, 20)),
    "quick": dict(trials=10, count=300, peer_count=200, peer_batched=30, seconds=3.0, window=256,
                  sizes=[5, 25, 50], frames=100, fsync=["always", "never"], links=(60, 5)),
    "smoke": dict(trials=1, count=20, peer_count=20, peer_batched=3, seconds=0.5, window=16,
                  sizes=[3], frames=10, fsync=["always"], scale_timeout=120, links=(3, 1)),
}

def run_script(name: str, args: list[str], results: Path) -> tuple[int, str]:
    """Run scripts/NAME.py ARGS from the repository root, echoing and keeping its output."""
    cmd = [sys.executable, f"scripts/{name}.py", *args]
    shown = "python " + " ".join(shlex.quote(a) for a in cmd[1:])
    print(f"\n$ {shown}", flush=True)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    began = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        with open(results / f"{name}.log", "w") as log:
            for line in proc.stdout:
                print("  " + line, end="", flush=True)
                log.write(line)
        proc.wait()
    except KeyboardInterrupt:
        # The child got the same Ctrl-C and stops its own processes; give it time to.
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        raise
    finally:
        if pid_alive(proc.pid):
            proc.kill()
            proc.wait()
    print(f"  ({name}: exit {proc.returncode}, {time.monotonic() - began:.0f} s)", flush=True)
    return proc.returncode, shown


def measure(args, mode: dict, results: Path) -> dict:
    runs = {}
    rel = lambda p: str(p.resolve().relative_to(ROOT)) if p.resolve().is_relative_to(ROOT) else str(p)  # noqa: E731
    runs["restart"] = run_script("bench_restart", [
        "--repeat", str(mode["trials"]), "--restarts", "0", "--signals", "KILL", "STOP",
        "--json", rel(results / "restart.json")], results)
    if not args.skip_peer:
        runs["pysyncobj"] = run_script("bench_pysyncobj", [
            "--trials", str(mode["trials"]), "--count", str(mode["peer_count"]),
            "--batched-count", str(mode["peer_batched"]), "--seconds", str(mode["seconds"]),
            "--proposers", str(PROPOSERS), "--window", str(mode["window"]), "--json", rel(results / "pysyncobj.json")],
            results)
    runs["commit"] = run_script("bench_commit", [
        "--fsync", *mode["fsync"], "--count", str(mode["count"]), "--clients", str(PROPOSERS),
        "--window", str(mode["window"]), "--seconds", str(mode["seconds"]), "--json", rel(results / "commit.json")],
        results)
    if not args.skip_scale:
        runs["scale"] = run_script("bench_scale", [
            "--agents-list", *map(str, mode["sizes"]), "--frames", str(mode["frames"]),
            "--json", rel(results / "scale.json"), "--plot", rel(results / "scale.png"),
            *(["--timeout", str(mode["scale_timeout"])] if mode.get("scale_timeout") else [])], results)
    seconds, kills = mode["links"]  # 5 agents over 20 ± 10 ms, 5 % loss links (issue 21)
    runs["links"] = run_script("bench_links", ["--duration", str(seconds), "--kills", str(kills),
                                               "--json", rel(results / "links.json")], results)
    return {k: {"exit": code, "command": shown, "log": f"{SCRIPTS[k]}.log"} for k, (code, shown) in runs.items()}


# --- the report ------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="shorter runs of everything (a few minutes)")
    size.add_argument("--smoke", action="store_true", help="the smallest run of every script (for the tests)")
    parser.add_argument("--skip-scale", action="store_true")
    parser.add_argument("--skip-peer", action="store_true", help="leave PySyncObj out")
    parser.add_argument("--sizes", type=int, nargs="+", help="scale: agents per run (overrides the mode)")
    parser.add_argument("--frames", type=int, help="scale: frames per run (overrides the mode)")
    parser.add_argument("--trials", type=int, help="failover trials per signal (overrides the mode)")
    parser.add_argument("--out", type=Path, default=ROOT / "BENCHMARKS.md")
    parser.add_argument("--results", type=Path, default=ROOT / "benchmarks", help="JSON, logs and the PNG")
    parser.add_argument("--note", help="a line for the top of BENCHMARKS.md (e.g. 'the machine was shared')")
    parser.add_argument("--render-only", action="store_true", help="rewrite --out from the JSON in --results")
    args = parser.parse_args(argv)
    interruptible()
    name = "smoke" if args.smoke else "quick" if args.quick else "full"
    mode = dict(MODES[name])
    for key in ("sizes", "frames", "trials"):
        if getattr(args, key) is not None:
            mode[key] = getattr(args, key)
    args.results.mkdir(parents=True, exist_ok=True)
    meta_file = args.results / "run.json"
    if args.render_only:
        meta = json.loads(meta_file.read_text()) if meta_file.exists() else {}
    else:
        cmdline = command_line(argv)
        print(f"command: {cmdline}", flush=True)
        for stale in SCRIPTS:
            (args.results / f"{stale}.json").unlink(missing_ok=True)
        began = time.monotonic()
        meta = {"command": cmdline, "mode": name, "machine": machine(), "load_start": os.getloadavg(),
                "note": args.note}
        meta["runs"] = measure(args, mode, args.results)
        meta["load_end"] = os.getloadavg()
        meta["wall_s"] = time.monotonic() - began
    meta["out_dir"] = str(args.out.resolve().parent)
    meta_file.write_text(json.dumps(meta, indent=1) + "\n")
    args.out.write_text(render(args.results, meta))
    print(f"\nwrote {args.out} ({meta.get('wall_s', 0) / 60:.1f} min of measuring)")
    # bench_pysyncobj exits 3 when PySyncObj is not installed: reported as not measured, not a failure.
    failed = [k for k, r in (meta.get("runs") or {}).items() if r["exit"] != 0 and (k, r["exit"]) != ("pysyncobj", 3)]
    if failed:
        print(f"these scripts failed: {', '.join(failed)} (see {args.results}/*.log)", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    exit_with(main)
