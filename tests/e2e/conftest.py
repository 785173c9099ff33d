"""The `cluster` fixture of the end-to-end tests: real agent processes
(cluster/testbed/processes.py), every one stopped at teardown."""

import pytest

from cluster.testbed.processes import Cluster


@pytest.fixture
def cluster(tmp_path):
    """A factory: `cluster(3, raft={...})` -> a `Cluster`, not started
    yet, in its own subdirectory of tmp_path.  Every cluster made is
    stopped at teardown, and no process may be left."""
    made: list[Cluster] = []

    def make(agents: int = 3, **kwargs) -> Cluster:
        c = Cluster(tmp_path / f"run{len(made)}", agents, **kwargs)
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
