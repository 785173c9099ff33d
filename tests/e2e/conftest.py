"""The `cluster` fixture of the end-to-end tests: real agent processes
(cluster/testbed/processes.py), every one stopped at teardown."""

import pytest

from cluster.testbed.base import made_clusters
from cluster.testbed.processes import Cluster


@pytest.fixture
def cluster(tmp_path):
    """A factory: `cluster(3, raft={...})` -> a `Cluster`, not started
    yet, in its own subdirectory of tmp_path.  Every cluster made is
    stopped at teardown, and no process may be left."""
    with made_clusters(Cluster, tmp_path) as make:
        yield make
