"""The `cluster` fixture of the in-process tests: agent nodes on one event
loop in the test's own process (cluster/testbed/inprocess.py), over real
loopback TCP and real disks in tmp_path, every one stopped at teardown."""

import pytest

from cluster.testbed.inprocess import InProcessCluster


@pytest.fixture
def cluster(tmp_path):
    """A factory: `cluster(3, raft={...})` -> an `InProcessCluster`, not
    started yet, in its own subdirectory of tmp_path.  Every cluster made
    is stopped at teardown, its loop and thread with it."""
    made: list[InProcessCluster] = []

    def make(agents: int = 3, **kwargs) -> InProcessCluster:
        c = InProcessCluster(tmp_path / f"run{len(made)}", agents, **kwargs)
        made.append(c)
        return c

    try:
        yield make
    finally:
        errors = []
        for c in made:
            try:
                c.stop()
            except AssertionError as exc:
                errors.append(str(exc))
        assert not errors, errors
