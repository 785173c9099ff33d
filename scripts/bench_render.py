"""BENCHMARKS.md written from the JSON files a `scripts/bench_all.py` run
left in its results directory: the targets, the failover, commit, scale and
links sections.  Nothing here measures; every figure is read from a file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from bench_links import section as links_section
from benchlib import ROOT, machine

PROPOSERS = 4  # many proposers, the same for both systems
SCRIPTS = {"restart": "bench_restart", "pysyncobj": "bench_pysyncobj", "commit": "bench_commit", "scale": "bench_scale",
           "links": "bench_links"}

ETCD_REFERENCE = [
    ("failover (SIGKILL of the leader -> next commit), median", "218 ms"),
    ("sequential commit latency p50", "1.8 ms"),
    ("throughput (client-bound)", "about 4,800 entries/s"),
]


# --- running ------------------------------------------------------------------------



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
    r100, r200, r300 = (scale_row(scale, n) for n in (100, 200, 300))

    def hold(r, fps: float):
        if r is None:
            return None, "not measured"
        ok = (not r["collapsed"] and (r["frames_per_s"] or 0) >= fps and r["elections"] == 1
              and r["voters"] == 5 and (r["frames"] or 0) >= r["frames_asked"])
        return ok, (f"{ms(r['frames_per_s'], 2)} frames/s, {r['elections']} election(s), {r['frames'] or 0} of "
                    f"{r['frames_asked']} frames, {r['voters']} voters"
                    f"{'' if r['voters_setting'] else ' (no voters setting: all vote)'}"
                    f"{'; ' + r['outcome'] if r['collapsed'] else ''}")

    def at(r, key: str, bound: float, unit: str, text=None):
        """A figure of one size's row: a row without it (no frame committed) misses the target."""
        if r is None:
            return "not measured", None
        if key not in r:
            return "not recorded", None  # a run of a script from before the figure
        value = r[key]
        if value is None:
            return f"none: {r['outcome']}", False
        return (text(value) if text else f"{ms(value, 2)} {unit}"), value <= bound

    for label, r in (("200 agents (5 voters) hold >= 9.5 frames/s over 300 frames, exactly one election", r200),
                     ("100 agents: the same", r100)):
        ok, text = hold(r, 9.5)
        rows.append((label, text, "", ok))
    for n, r in ((200, r200), (100, r100)):
        text, ok = at(r, "failure_rows", 0, "", lambda v: f"{v}")
        rows.append((f"{n} agents, no fault injected: 0 `failure` rows in events.csv", text, "", ok))
    text, ok = at(r200, "rss_mib_max", 40, "MiB", lambda v: f"peak {ms(v)} MiB, mean {ms(r200['rss_mib_mean'])} MiB")
    rows.append(("RSS per node <= 40 MiB (200 agents; peak of any node)", text, "", ok))
    text, ok = at(r100, "commit_p50_ms", 5, "ms")
    rows.append(("commit p50 <= 5 ms at 100 agents", text, "", ok))
    text, ok = at(r100, "startup_to_first_frame_s", 10, "s")
    rows.append(("`up --agents 100` reaches its first committed frame within 10 s", text, "", ok))
    ok, text = hold(r300, 9.0)
    if r300 is not None:
        text += f"; CPU per learner per frame {ms(r300.get('learner_cpu_ms_per_frame'), 2)} ms"
    rows.append(("stretch: 300 agents at >= 9 frames/s (one election)", text, "", ok))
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
    out = ["## Targets (issues 8 and 22, DESIGN.md)", "", "| target | ours, this run | peer, this run | verdict |",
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
                "samples / VmHWM peak (a node forked by the zygote shares most of its pages with it, and RSS "
                "counts them all); CPU ms per frame: while framing, the busiest voter's (the leader's) and the "
                "median learner's; handshakes / refused: connections made and refused, summed over the nodes' "
                "last status; failure rows: `failure` rows in the run's merged events.csv, every one "
                "false since no fault is injected.", ""]
    return out
