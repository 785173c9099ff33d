"""`rafting-cluster web [RUN] [--port P]`: the web view from outside the
supervisor -- of a running run (its supervisor asked over the control
socket, as every verb asks it) or, once the run is finished, its replay.
(`up --web` serves the live view from the supervisor itself: cluster/web/.)
Serves until Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import asyncio
import signal
from pathlib import Path

from cluster.cli.control import CliError, Failed
from cluster.cli.verbs import Verbs


def add_verbs(verbs: Verbs) -> None:
    from cluster.web.server import DEFAULT_PORT

    p = verbs.add("web", cmd_web, "serve the web view of a running run, or the replay of a finished one, "
                             "on 127.0.0.1 (a tokenized URL, like Jupyter's)")
    p.add_argument("run", type=Path, nargs="?", default=None, metavar="RUN",
                   help="the run directory (or --run-dir; default: runs/latest)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"the port (default: {DEFAULT_PORT}; 0: any free one)")


def cmd_web(args) -> int:
    from cluster.record.run import Run

    if args.run is not None and args.run_dir is not None and Path(args.run).resolve() != Path(args.run_dir).resolve():
        raise CliError(f"two run directories given: {args.run} and --run-dir {args.run_dir}")
    if not 0 <= args.port < 65536:
        raise CliError(f"--port must be 0..65535, got {args.port}")
    run = Run.load(args.run if args.run is not None else args.run_dir)
    return asyncio.run(_serve(run, args.port))


async def _serve(run, port: int) -> int:
    from cluster.web import control
    from cluster.web.live import LiveView
    from cluster.web.replay import ReplayView
    from cluster.web.server import WebServer

    if run.supervisor_pid() is not None:
        view = LiveView(run, lambda request: control.ask(run.control_socket, request))
        what = f"live view of {run.path}"
    else:
        view = ReplayView(run)
        if not view.frame_numbers:
            raise Failed(f"{run.path} has no frames to replay")
        what = f"replay of {run.path} ({view.frame_numbers[-1] + 1} frames, {view.duration:.1f} s)"
    server = WebServer(view, port=port)
    try:
        url = await server.start()
    except OSError as exc:
        raise Failed(f"cannot serve the web view on 127.0.0.1:{port}: {exc}") from None
    print(f"{what}\nweb view: {url}", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await stop.wait()
    finally:
        await server.stop()
    return 0
