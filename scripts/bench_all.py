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

from bench_links import section as links_section
from benchlib import ROOT, command_line, interruptible, machine, pid_alive

MODES = {
    #            failover trials, our sequential count, peer unbatched / batched count, throughput s,
    #            proposals in flight per proposer (the same for both systems), scale sizes, scale frames,
    #            fsync policies of bench_commit
    "full": dict(trials=30, count=1000, peer_count=500, peer_batched=100, seconds=10.0, window=256,
                 sizes=[5, 25, 50, 100, 150, 200], frames=300, fsync=["always", "never"], links=(300, 20)),
    "quick": dict(trials=10, count=300, peer_count=200, peer_batched=30, seconds=3.0, window=256,
                  sizes=[5, 25, 50], frames=100, fsync=["always", "never"], links=(60, 5)),
    "smoke": dict(trials=1, count=20, peer_count=20, peer_batched=3, seconds=0.5, window=16,
                  sizes=[3], frames=10, fsync=["always"], scale_timeout=120, links=(3, 1)),
}
PROPOSERS = 4  # many proposers, the same for both systems
SCRIPTS = {"restart": "bench_restart", "pysyncobj": "bench_pysyncobj", "commit": "bench_commit", "scale": "bench_scale",
           "links": "bench_links"}

ETCD_REFERENCE = [
    ("failover (SIGKILL of the leader -> next commit), median", "218 ms"),
    ("sequential commit latency p50", "1.8 ms"),
    ("throughput (client-bound)", "about 4,800 entries/s"),
]


# --- running ------------------------------------------------------------------------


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


def load(results: Path, name: str) -> dict | None:
    try:
        return json.loads((results / f"{name}.json").read_text())
    except (OSError, ValueError):
        return None


def ms(value, digits: int = 1) -> str:
    return "–" if value is None else f"{value:,.{digits}f}"


def verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("**met**" if ok else "**missed**")


def spread_cells(s: dict | None, digits: int = 1) -> str:
    if not s or not s.get("n"):
        return "– | – | – | – | 0"
    extra = f" ({s['missing']} timed out)" if s.get("missing") else ""
    return (f"{ms(s['median'], digits)} | {ms(s['p90'], digits)} | {ms(s['p99'], digits)} | "
            f"{ms(s['max'], digits)} | {s['n']}{extra}")


def scale_row(scale: dict | None, agents: int) -> dict | None:
    if not scale:
        return None
    return next((r for r in scale["rows"] if r["agents"] == agents), None)


def render(results: Path, meta: dict) -> str:
    restart, peer, commit, scale = (load(results, n) for n in ("restart", "pysyncobj", "commit", "scale"))
    m = meta.get("machine") or machine()
    out = ["# Benchmarks", ""]
    out += [f"Written by `python scripts/bench_all.py` (the exact command is under Commands) on {m['date_utc']} "
            f"({meta.get('mode', '?')} mode, {meta.get('wall_s', 0) / 60:.1f} minutes); every figure below was "
            "measured in that one run, ours beside its peer. Rerun it to replace this file.", ""]
    load_start, load_end = meta.get("load_start"), meta.get("load_end")
    if meta.get("note"):
        out += [f"> **Note.** {meta['note']}", ""]
    if load_start:
        # Only the start tells of other work: the end counts this run's own
        # processes (the last scale runs start up to 200 of them).
        busy = load_start[0] > (m.get("nproc") or 1)
        out += [f"Load average (1/5/15 min) at the start: {' / '.join(f'{x:.1f}' for x in load_start)}; "
                f"at the end: {' / '.join(f'{x:.1f}' for x in load_end) if load_end else '–'}"
                + " (the end counts this run's own processes)"
                + (" — **the machine was busy with other work, so these figures are pessimistic**." if busy else
                   "."), ""]

    out += ["## Machine", "", "| | |", "|---|---|"]
    out += [f"| CPUs (nproc) | {m.get('nproc')} |", f"| CPU | {m.get('cpu')} |", f"| kernel | {m.get('kernel')} |",
            f"| Python | {m.get('python')} |",
            "| packages | " + ", ".join(f"{k} {v}" for k, v in (m.get("packages") or {}).items() if v) + " |",
            f"| commit measured | {m.get('commit')}{' (with uncommitted changes)' if m.get('dirty') else ''} |", ""]

    out += ["## Commands", "", "```", meta.get("command", "python scripts/bench_all.py")]
    out += [r["command"] + ("" if r["exit"] == 0 else f"    # exit status {r['exit']}")
            for r in (meta.get("runs") or {}).values()]
    out += ["```", ""]

    out += targets(restart, peer, commit, scale)
    out += failover_section(restart, peer)
    out += commit_section(commit, peer)
    out += scale_section(scale, results, meta)
    out += links_section(load(results, "links"))
    failed = [(k, r) for k, r in (meta.get("runs") or {}).items() if r["exit"] not in (0, 3)]
    if failed:
        out += ["## Scripts that failed in this run", ""]
        here = Path(meta.get("out_dir", ROOT)).resolve()
        logs = {k: os.path.relpath((results / r.get("log", SCRIPTS[k] + ".log")).resolve(), here) for k, r in failed}
        out += [f"- `{r['command']}` exited with status {r['exit']}; its output is in `{logs[k]}`; what it "
                "measured before that, if anything, is in the tables above." for k, r in failed]
        out += [""]
    out += ["## References measured elsewhere", "",
            "Not measured in this run. etcd 3.4 on the same kind of machine (2 cores, 5 members on loopback, "
            "heartbeat 50 ms, election timeout 150–300 ms), as quoted in DESIGN.md (\"Targets\"), from etcd's "
            "own tooling:", "", "| etcd 3.4 | figure |", "|---|---|"]
    out += [f"| {what} | {value} |" for what, value in ETCD_REFERENCE]
    out += ["", "## Method", "",
            "- Failover: five nodes, formation at 10 Hz; the leader gets SIGKILL (or SIGSTOP) and the survivors' "
            "status is polled every 2 ms until one leads in a later term and until one has applied a frame "
            "past the last frame at the kill (the next committed entry). A killed node is restarted, a "
            "stopped one continued, and all are caught up before the next trial. PySyncObj's nodes "
            "(scripts/pysyncobj_node.py) drive frames the same way our agents do (a new leader proposes at "
            "once); its connectionRetryTime is 0.5 s instead of 5 s so that a restarted node rejoins quickly "
            "between trials.",
            "- Sequential commit latency: ours is measured inside the leader (propose -> applied there, over a "
            "kept-open admin connection; the client's own figure, one loopback round trip more, is beside it). "
            "PySyncObj's is measured inside its leader's process (`sync=True`), which spares it that round trip.",
            f"- Throughput: {PROPOSERS} proposers with the stated number of proposals in flight each for the "
            "stated time, "
            "committed entries per second up to the last answer. Ours come over TCP admin connections from a "
            "separate client process; PySyncObj's proposers are threads inside its leader's process (it has "
            "no client protocol), sharing that process's GIL with its Raft loop.",
            "- PySyncObj keeps its log in memory and never fsyncs; with fsync \"always\" ours fsyncs before "
            "every answer (group commit).", ""]
    return "\n".join(out)


def targets(restart, peer, commit, scale) -> list[str]:
    rows = []
    r100, r200 = scale_row(scale, 100), scale_row(scale, 200)

    def hold(r):
        if r is None:
            return None, "not measured"
        ok = (not r["collapsed"] and (r["frames_per_s"] or 0) >= 9.5 and r["elections"] == 1
              and r["voters"] == 5 and (r["frames"] or 0) >= r["frames_asked"])
        return ok, (f"{ms(r['frames_per_s'], 2)} frames/s, {r['elections']} election(s), {r['frames'] or 0} of "
                    f"{r['frames_asked']} frames, {r['voters']} voters"
                    f"{'' if r['voters_setting'] else ' (no voters setting: all vote)'}"
                    f"{'; ' + r['outcome'] if r['collapsed'] else ''}")

    def at_100(key: str, bound: float, unit: str, text=None):
        """A figure of the 100-agent row: a row without it (no frame committed) misses the target."""
        if r100 is None:
            return "not measured", None
        value = r100[key]
        if value is None:
            return f"none: {r100['outcome']}", False
        return (text(value) if text else f"{ms(value, 2)} {unit}"), value <= bound

    for label, r in (("100 agents (5 voters) hold >= 9.5 frames/s over 300 frames, exactly one election", r100),
                     ("stretch: the same at 200 agents", r200)):
        ok, text = hold(r)
        rows.append((label, text, "", ok))
    text, ok = at_100("commit_p50_ms", 5, "ms")
    rows.append(("commit p50 <= 5 ms at 100 agents", text, "", ok))
    for n, r in ((100, r100), (200, r200)):
        false_rows = None if r is None else r.get("failure_rows")
        rows.append((f"{n} agents, no fault injected: 0 `failure` rows in events.csv",
                     "not measured" if r is None else "not recorded" if false_rows is None else f"{false_rows}",
                     "", None if false_rows is None else false_rows == 0))
    text, ok = at_100("startup_to_first_frame_s", 10, "s")
    rows.append(("`up --agents 100` reaches its first committed frame within 10 s", text, "", ok))
    text, ok = at_100("rss_mib_max", 40, "MiB", lambda v: f"peak {ms(v)} MiB, mean {ms(r100['rss_mib_mean'])} MiB")
    rows.append(("RSS per node <= 40 MiB (100 agents; peak of any node)", text, "", ok))
    fo = (restart or {}).get("failover", {})
    pf = (peer or {}).get("failover", {})
    for sig, bound in (("KILL", 60), ("STOP", 200)):
        ours = fo.get(sig, {}).get("to_next_frame_ms", {}).get("median")
        theirs = pf.get(sig, {}).get("to_next_frame_ms", {}).get("median")
        rows.append((f"5 agents: failover median <= {bound} ms after SIG{sig} (-> next committed frame)",
                     f"{ms(ours)} ms" if ours else "not measured",
                     f"PySyncObj {ms(theirs)} ms" if theirs else "", None if ours is None else ours <= bound))
    p99 = fo.get("KILL", {}).get("to_next_frame_ms", {}).get("p99")
    rows.append(("DESIGN: failover p99 <= 400 ms after SIGKILL", f"{ms(p99)} ms" if p99 else "not measured", "",
                 None if p99 is None else p99 <= 400))
    always = ((commit or {}).get("fsync") or {}).get("always")
    unb = ((peer or {}).get("commit") or {}).get("unbatched")
    rows.append(("5 agents: commit p50 <= 1 ms with fsync always (inside the leader)",
                 f"{ms(always['leader_p50'], 3)} ms (client {ms(always['client_p50'], 3)} ms)" if always else
                 "not measured", f"PySyncObj unbatched {ms(unb['p50'], 3)} ms, no fsync" if unb else "",
                 None if not always else always["leader_p50"] <= 1.0))
    bat = ((peer or {}).get("commit") or {}).get("batched")
    ours_t = always and always.get("pipelined")
    theirs_t = bat and bat["throughput"]["entries_per_s"]
    rows.append(("throughput with fsync always >= 2 x PySyncObj batched (same run)",
                 f"{ms(ours_t, 0)} entries/s" if ours_t else "not measured",
                 f"PySyncObj batched {ms(theirs_t, 0)} entries/s (x2 = {ms(2 * theirs_t, 0)})" if theirs_t else
                 "PySyncObj not measured",
                 None if not (ours_t and theirs_t) else ours_t >= 2 * theirs_t))
    out = ["## Targets (issue 8, DESIGN.md)", "", "| target | ours, this run | peer, this run | verdict |",
           "|---|---|---|---|"]
    out += [f"| {a} | {b} | {c} | {verdict(ok)} |" for a, b, c, ok in rows]
    met, missed = sum(ok is True for *_, ok in rows), sum(ok is False for *_, ok in rows)
    out += ["", f"{met} met, {missed} missed, {len(rows) - met - missed} not measured in this run.", ""]
    return out


def failover_section(restart, peer) -> list[str]:
    out = ["## Failover (5 nodes, loopback, heartbeat 50 ms, election timeout 150–300 ms)", "",
           "Times in ms from the signal to the leader.", "",
           "| system | signal | measured until | median | p90 | p99 | max | trials |",
           "|---|---|---|---|---|---|---|---|"]
    notes: list[str] = []
    for who, data in (("rafting (ours)", restart), ("PySyncObj " + str((peer or {}).get("version", "")), peer)):
        if not data or "failover" not in data:
            reason = (peer or {}).get("skipped", "not run") if data is peer else "not run"
            out.append(f"| {who} | – | {reason} | – | – | – | – | – |")
            continue
        for sig, f in data["failover"].items():
            out.append(f"| {who} | SIG{sig} | next committed frame | {spread_cells(f.get('to_next_frame_ms'))} |")
            out.append(f"| {who} | SIG{sig} | a survivor polled as leader | {spread_cells(f.get('to_leader_ms'))} |")
            if f.get("aborted"):
                notes.append(f"{who}, SIG{sig}: **{f['aborted']}**")
    if notes:
        out += [""] + [f"- {n}" for n in notes]
    if restart:
        out += ["", f"Ours: {restart.get('terms_with_leader')} terms with a leader, "
                    f"{restart.get('unprovoked_elections')} unprovoked election(s), "
                    f"{restart.get('candidate_events')} candidate events, two leaders in a term: "
                    f"{restart.get('two_leader_terms') or 'never'}."]
    return out + [""]


def commit_section(commit, peer) -> list[str]:
    out = ["## Commit latency and throughput (5 nodes, 100-byte entries)", "",
           "| system | setting | sequential p50 ms | p90 ms | p99 ms | n | throughput, entries/s |",
           "|---|---|---|---|---|---|---|"]
    for fsync, error in ((commit or {}).get("errors") or {}).items():
        out.append(f"| rafting | fsync {fsync} | **failed**: {error} | | | | |")
    for fsync, r in ((commit or {}).get("fsync") or {}).items():
        out.append(f"| rafting, inside the leader | fsync {fsync} | {ms(r['leader_p50'], 3)} | "
                   f"{ms(r['leader_p90'], 3)} | {ms(r['leader_p99'], 3)} | {r.get('count', '–')} | "
                   f"{ms(r['pipelined'], 0)} |")
        out.append(f"| rafting, at the client | fsync {fsync} | {ms(r['client_p50'], 3)} | {ms(r['client_p90'], 3)} "
                   f"| {ms(r['client_p99'], 3)} | {r.get('count', '–')} | |")
    for key, r in ((peer or {}).get("commit") or {}).items():
        t = r["throughput"]
        note = f" ({t['failed']} failed)" if t.get("failed") else ""
        out.append(f"| PySyncObj, inside the leader | {key} (no fsync) | {ms(r['p50'], 3)} | {ms(r['p90'], 3)} | "
                   f"{ms(r['p99'], 3)} | {r['count']} | {ms(t['entries_per_s'], 0)}{note} |")
    if peer and peer.get("skipped"):
        out.append(f"| PySyncObj | – | {peer['skipped']} | | | | |")
    for error in (peer or {}).get("errors") or []:
        if not error.startswith("SIG"):
            out += ["", f"PySyncObj {error.split(':')[0]}: **failed**: {error.split(':', 1)[1].strip()}"]
    if commit:
        out += ["", f"Throughput: {commit.get('clients')} proposers x {commit.get('window')} in flight for "
                    f"{commit.get('seconds')} s each."]
        for fsync, r in (commit.get("fsync") or {}).items():
            if r.get("leader_changes"):
                out.append(f"Ours, fsync {fsync}: **the leadership moved {len(r['leader_changes'])} time(s) during "
                           "the measurements** (no fault injected); each interrupted one was measured again on the "
                           "new leader.")
            if r.get("concurrent"):
                out.append(f"Ours, fsync {fsync}: {r['concurrent']:,.0f} entries/s with {commit.get('clients')} "
                           "clients each waiting for every answer (no pipelining).")
    return out + [""]


def scale_section(scale, results: Path, meta: dict) -> list[str]:
    out = ["## Scale: one machine, N agent processes", ""]
    if not scale:
        return out + ["Not run.", ""]
    from bench_scale import table

    out += [scale["note"] + ".", "", f"`{scale['command']}`", "", table(scale["rows"])]
    png = results / "scale.png"
    if png.exists():
        link = os.path.relpath(png.resolve(), Path(meta.get("out_dir", ROOT)).resolve())
        out += [f"![frames/s and commit latency against agents]({link})", "", f"Plot: `{link}`."]
    out += ["", "frames/s: the framing rate, node 0's frames from its first committed frame to its last over their "
                "time (start-up excluded) -- summary.json's frames_per_second has the same definition, timed by "
                "the nodes' first-frame and last-frame rows; interval: the gaps between frames as node 0's "
                "positions.csv shows them (sampled every 5 ms); commit: propose -> applied at the leader "
                "(summary.json); start-up: from the Popen of `up` to node 0's first committed frame / the first "
                "`leader` row (summary.json's startup_s counts from the supervisor's `up` row instead, so it "
                "leaves out the CLI's own start); CPU: % of one core over each node's life; RSS: VmRSS mean of "
                "samples / VmHWM peak; failure rows: `failure` rows in the run's merged events.csv, every one "
                "false since no fault is injected.", ""]
    return out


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
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
