"""A deployment's cluster file read as `status` and `forget-lost-tail` read
a run directory (`--cluster FILE --token-file T`): the founders' addresses,
the token, no pids."""

from __future__ import annotations

import dataclasses
import os

from cluster.rundir import RunDirError
from rafting import cluster_file
from rafting.settings import Settings


class FileView:
    """What `status` reads from a run directory, read from a deployment's
    cluster file instead: the founders' addresses, the token, no pids."""

    def __init__(self, path, token_file) -> None:
        self.path = path
        self.nodes = cluster_file.load(path)
        self.token_file = token_file

    def settings(self) -> Settings:
        settings = Settings.from_file(self.path)
        return dataclasses.replace(settings, cluster=dataclasses.replace(settings.cluster, cluster_file=str(self.path)))

    def token(self) -> str:
        try:
            token = open(self.token_file).read().strip() if self.token_file else os.environ.get("RAFTING_TOKEN", "")
        except OSError as exc:
            raise RunDirError(f"cannot read the token file: {exc}") from None
        if not token:
            raise RunDirError("no cluster token: give --token-file or set RAFTING_TOKEN")
        return token

    def node_ids(self) -> list[int]:
        return sorted(self.nodes)

    def pid(self, node_id: int) -> None:
        return None

    def address(self, node_id: int, settings=None) -> tuple[str, int]:
        return self.nodes[node_id].address
