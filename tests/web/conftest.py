"""Fixtures of the web view's tests: a real cluster served with `up --web`
(every process it started checked gone at the end), the API asked over
HTTP with or without the view's token, and a headless Chromium driven by
Playwright -- Debian's /usr/bin/chromium (Playwright's own download is not
reachable here); without one the browser tests are skipped, saying why."""

from __future__ import annotations

import json
import os
import shutil
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from cluster.ports import free_base_port
from tests.detached import Detached

HOST = "127.0.0.1"
CHROMIUM = os.environ.get("RAFTING_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def browser_missing() -> str | None:
    """Why no browser test can run here, or None."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is not installed (pip install -e '.[test]')"
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)) and not shutil.which("chromium"):
        return f"no Chromium at {CHROMIUM} (Debian: apt-get install chromium; .ci/run installs it)"
    return None


class WebRun(Detached):
    """`rafting-cluster up --detach --web PORT` in a run directory of its own."""

    def __init__(self, path: Path, agents: int = 5) -> None:
        super().__init__(path, agents)
        self.port = free_base_port(HOST, 1)
        self.extra = ["--web", self.port, "--heartbeat-ms", 40]

    def start(self) -> "WebRun":
        super().start()
        self.url = (self.run / "web.url").read_text().strip()
        self.token = self.url.split("token=", 1)[1]
        return self

    def api(self, path: str, body: dict | None = None, token: str | None = "", timeout: float = 60.0):
        """(HTTP status, JSON answer) of GET path, or of POST path with `body`;
        the view's token unless `token` is given (None: no token at all)."""
        return api(f"http://{HOST}:{self.port}", path, body, self.token if token == "" else token, timeout)


def api(base: str, path: str, body: dict | None, token: str | None, timeout: float = 60.0):
    headers = {"Authorization": f"Bearer {token}"} if token is not None else {}
    data = None
    if body is not None:
        data, headers["Content-Type"] = json.dumps(body).encode(), "application/json"
    request = urllib.request.Request(base + path, data=data, headers=headers, method="POST" if body is not None else "GET")
    try:
        with urllib.request.urlopen(request, timeout=timeout) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"{}")


@pytest.fixture(scope="module")
def web_run(tmp_path_factory):
    """One served cluster of 5 agents for a module's tests (they leave it with 5 nodes)."""
    run = WebRun(tmp_path_factory.mktemp("web")).start()
    try:
        yield run
    finally:
        run.stop()


@pytest.fixture(scope="module")
def browser():
    why = browser_missing()
    if why:
        pytest.skip(why)
    from playwright.sync_api import sync_playwright

    path = CHROMIUM if os.path.isfile(CHROMIUM) else shutil.which("chromium")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=path, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()
