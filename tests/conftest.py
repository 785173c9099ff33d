"""Test-wide settings.  Under CI (CI=true) Hypothesis runs derandomized, so a
submission's verdict does not depend on the draw; locally it explores afresh
each run, and a failure prints the example that replays it."""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") == "true" else "dev")


def pytest_addoption(parser):
    parser.addoption("--soak", action="store_true", default=False,
                     help="also run the long soaks (many more simulator seeds, minutes of real-process chaos)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--soak"):
        return
    import pytest

    skip = pytest.mark.skip(reason="a long soak: run with --soak")
    for item in items:
        if "soak" in item.keywords:
            item.add_marker(skip)


def pytest_configure(config):
    config.addinivalue_line("markers", "soak: a long soak, run only with --soak")
