"""The `cluster` fixture of the in-process tests: agent nodes on one event
loop in the test's own process (cluster/testbed/inprocess.py), over real
loopback TCP and real disks in tmp_path, every one stopped at teardown."""

import pytest

from cluster.testbed.base import made_clusters
from cluster.testbed.inprocess import InProcessCluster


@pytest.fixture
def cluster(tmp_path):
    """A factory: `cluster(3, raft={...})` -> an `InProcessCluster`, not
    started yet, in its own subdirectory of tmp_path.  Every cluster made
    is stopped at teardown, its loop and thread with it."""
    with made_clusters(InProcessCluster, tmp_path) as make:
        yield make
