"""Test-wide settings.  Under CI (CI=true) Hypothesis runs derandomized, so a
submission's verdict does not depend on the draw; locally it explores afresh
each run, and a failure prints the example that replays it."""

import os

import pytest
from hypothesis import settings

_LEFT_OUT = pytest.StashKey[int]()

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") == "true" else "dev")


def pytest_addoption(parser):
    parser.addoption("--all", action="store_true", default=False,
                     help="the full tier, as CI runs it: every real-process run, scenario, netns host, "
                          "benchmark smoke run and type check (tests/tiers.py)")
    parser.addoption("--soak", action="store_true", default=False,
                     help="also run the long soaks (many more simulator seeds, minutes of real-process chaos)")


def pytest_collection_modifyitems(config, items):
    import pytest

    from pathlib import Path

    from tests import tiers

    if config.getoption("--all"):
        if not config.args or config.args == ["tests"]:  # a whole collection: every entry must still name a test
            stale = tiers.unmatched([item.nodeid for item in items])
            if stale:
                raise pytest.UsageError(f"tests/tiers.py names tests that no longer exist: {stale}")
    else:
        # A test file named on the command line runs whatever its tier.
        named = {Path(arg.split("::")[0]).resolve() for arg in config.args if ".py" in arg}
        left_out = {item.nodeid for item in items
                    if tiers.in_full_tier(item.nodeid) and Path(item.path).resolve() not in named}
        if left_out:
            config.hook.pytest_deselected(items=[item for item in items if item.nodeid in left_out])
            items[:] = [item for item in items if item.nodeid not in left_out]
            config.stash[_LEFT_OUT] = len(left_out)
    if not config.getoption("--soak"):
        skip = pytest.mark.skip(reason="a long soak: run with --soak")
        for item in items:
            if "soak" in item.keywords:
                item.add_marker(skip)


def pytest_terminal_summary(terminalreporter, config):
    left_out = config.stash.get(_LEFT_OUT, 0)
    if left_out:
        terminalreporter.write_line(f"{left_out} tests of the full tier were not run: python -m pytest --all "
                                    "runs them (tests/tiers.py)")


def pytest_configure(config):
    config.addinivalue_line("markers", "soak: a long soak, run only with --soak")
