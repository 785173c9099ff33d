"""The crash-state explorer says what it checked at the end of every run
that includes it (how many crash states, how long), not only with -s."""

import pytest

EXPLORED = pytest.StashKey[list]()


def pytest_configure(config):
    config.stash[EXPLORED] = []


def pytest_terminal_summary(terminalreporter, config):
    for line in config.stash.get(EXPLORED, []):
        terminalreporter.write_line(f"crash-state explorer: {line}")
