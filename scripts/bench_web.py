#!/usr/bin/env python3
"""What the web view costs and how fresh it is, on a real cluster.

    PYTHONPATH=$PWD python scripts/bench_web.py --agents 5 --seconds 20
    PYTHONPATH=$PWD python scripts/bench_web.py --agents 100 --voters 5 --seconds 20

Starts `rafting-cluster up --detach --web PORT` (every process it starts is
stopped at the end, by pid), then measures, each over --seconds:

- the supervisor's CPU (user + system seconds per second, from
  /proc/PID/stat) with the view served and no page open, then with one
  page open in headless Chromium (Debian's /usr/bin/chromium, through
  Playwright) following the stream -- the difference is the view's cost;
- the latency from the leader applying a frame to the page having drawn
  it (and, beside, to a plain HTTP client of the stream receiving it): a thread here polls the leader's positions.csv every millisecond and
  stamps the moment each frame's rows appear (the leader writes them as it
  applies the frame, right after its commit); the page's `render` is
  wrapped to stamp (Date.now()) each new frame it draws.  Same machine,
  same clock.  Frames the page skips (it draws the newest) count for none.

Prints one JSON object (and --json FILE writes it).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

from benchlib import cmdline, percentile
from cluster.ports import free_base_port

REPO = Path(__file__).resolve().parent.parent

HOST = "127.0.0.1"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
TICKS = os.sysconf("SC_CLK_TCK")


def cli(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cluster.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def cpu_rate(pid: int, seconds: float) -> float:
    began, c0 = time.monotonic(), cpu_seconds(pid)
    time.sleep(seconds)
    return (cpu_seconds(pid) - c0) / (time.monotonic() - began)


class StreamClock(threading.Thread):
    """Stamps when each frame's state first arrives on the stream (a plain
    HTTP client beside the page: the server's part of the latency)."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url, self.seen, self.stop = url, {}, threading.Event()

    def run(self) -> None:
        with urllib.request.urlopen(self.url, timeout=30) as r:
            while not self.stop.is_set():
                line = r.readline()
                if line.startswith(b"data: "):
                    self.seen.setdefault(json.loads(line[6:])["position_frame"], time.time())


class FrameClock(threading.Thread):
    """Stamps when each frame first appears in a positions.csv."""

    def __init__(self, path: Path) -> None:
        super().__init__(daemon=True)
        self.path, self.seen, self.stop = path, {}, threading.Event()

    def run(self) -> None:
        offset, partial = os.path.getsize(self.path), b""
        while not self.stop.is_set():
            size = os.path.getsize(self.path)
            if size > offset:
                with open(self.path, "rb") as f:
                    f.seek(offset)
                    chunk = f.read(size - offset)
                now = time.time()
                offset = size
                lines = (partial + chunk).split(b"\n")
                partial = lines.pop()
                for line in lines:
                    frame = line.split(b",", 1)[0]
                    if frame.isdigit():
                        self.seen.setdefault(int(frame), now)
            time.sleep(0.001)


def _spread(ms: list[float]) -> dict | None:
    return {"n": len(ms), "p50": percentile(ms, 0.5), "p90": percentile(ms, 0.9), "max": max(ms)} if ms else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=5)
    ap.add_argument("--voters", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--run-dir", type=Path, default=None)
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    import tempfile

    run = args.run_dir or Path(tempfile.mkdtemp(prefix="bench-web-")) / "run"
    base, port = free_base_port(HOST, args.agents + 4), free_base_port(HOST, 1)
    extra = ["--voters", args.voters] if args.voters else []
    up = cli("up", "--agents", args.agents, *extra, "--base-port", base, "--run-dir", run, "--detach", "--web", port)
    if up.returncode != 0:
        print(up.stdout, up.stderr, file=sys.stderr)
        return 1
    out: dict = {"agents": args.agents, "seconds": args.seconds}
    try:
        sup = int((run / "supervisor.pid").read_text())
        url = (run / "web.url").read_text().strip()
        time.sleep(3)  # past the start
        out["supervisor_cpu_no_page"] = cpu_rate(sup, args.seconds)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=args.chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(url)
            page.wait_for_function("document.getElementById('swarm').dataset.agents > '0'", timeout=60000)
            page.evaluate("""() => { window.drawn = {}; const draw = render;
                render = (s) => { draw(s); if (!(s.position_frame in window.drawn))
                                  window.drawn[s.position_frame] = Date.now() / 1000; }; }""")
            request = urllib.request.Request(f"http://{HOST}:{port}/api/state",
                                             headers={"Authorization": f"Bearer {url.split('token=')[1]}"})
            with urllib.request.urlopen(request, timeout=30) as r:
                state = json.loads(r.read())
            clock = FrameClock(run / "nodes" / str(state["leader"]) / "positions.csv")
            clock.start()
            out["supervisor_cpu_page_open"] = cpu_rate(sup, args.seconds)
            stream = StreamClock(f"http://{HOST}:{port}/api/stream?token={url.split('token=')[1]}")
            stream.start()  # after the CPU figure: it is a second client
            time.sleep(args.seconds / 2)
            clock.stop.set()
            stream.stop.set()
            drawn = {int(k): v for k, v in page.evaluate("window.drawn").items() if k != "null"}
            updates = page.evaluate("view.updates")
            browser.close()
        lat = sorted((drawn[f] - clock.seen[f]) * 1000 for f in drawn if f in clock.seen)
        streamed = sorted((stream.seen[f] - clock.seen[f]) * 1000 for f in stream.seen if f in clock.seen)
        out |= {"frames_applied": len(clock.seen), "frames_drawn": len(lat), "page_updates": updates,
                "apply_to_page_drawn_ms": _spread(lat), "apply_to_stream_ms": _spread(streamed),
                "load_average": os.getloadavg()[0]}
        out["view_cpu"] = out["supervisor_cpu_page_open"] - out["supervisor_cpu_no_page"]
    finally:
        pids = [int(p.read_text()) for p in (run / "nodes").glob("*/pid") if p.read_text().strip()]
        cli("down", "--run-dir", run)
        for pid in pids:  # what `down` left (none, normally): only this run's nodes
            if str(run) in cmdline(pid):
                os.kill(pid, signal.SIGKILL)
    print(json.dumps(out, indent=1))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
