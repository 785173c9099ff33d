"""The static cluster file ([nodes] id = "host:port"): what it accepts, and
that every bad file is refused with the file, the key and the reason."""

from __future__ import annotations

import argparse

import pytest

from rafting import cluster_file
from rafting.addresses import AddressBook
from rafting.cluster_file import ClusterFileError
from rafting.node_cli import load_settings, placement
from rafting.settings import Settings, SettingsError


def write(tmp_path, text: str):
    path = tmp_path / "cluster.toml"
    path.write_text(text)
    return path


def test_nodes_table_maps_ids_to_addresses_and_optional_data_dirs(tmp_path):
    path = write(tmp_path, '[nodes]\n0 = "10.0.0.1:4321"\n1 = { address = "10.0.0.2:4400", data_dir = "/var/lib/r" }\n'
                           '2 = "[fd00::3]:4321"\n')
    nodes = cluster_file.load(path)
    assert sorted(nodes) == [0, 1, 2]
    assert nodes[0].address == ("10.0.0.1", 4321) and nodes[0].data_dir is None
    assert nodes[1].address == ("10.0.0.2", 4400) and nodes[1].data_dir == "/var/lib/r"
    assert nodes[2].address == ("fd00::3", 4321) and str(nodes[2]) == "[fd00::3]:4321"


def test_the_address_book_comes_from_the_cluster_file_when_there_is_one(tmp_path):
    path = write(tmp_path, '[nodes]\n0 = "10.0.0.1:4321"\n1 = "10.0.0.2:4321"\n')
    settings = Settings.from_dict({"cluster": {"cluster_file": str(path)}})
    book = AddressBook.of(settings)
    path.write_text('[nodes]\n0 = "10.9.9.9:1"\n')  # read once, when the book was made
    assert book.address(1) == ("10.0.0.2", 4321)
    assert book.address(7) == ("127.0.0.1", 4321 + 7)  # not in the file: host:base_port+id


@pytest.mark.parametrize("text, key, reason", [
    ('[cluster]\nagents = 3\n', "", "no [nodes] table"),
    ('nodes = 3\n', "", "[nodes] must be a table"),
    ('[nodes]\n', "", "at least one node"),
    ('[nodes]\nzero = "10.0.0.1:1"\n', "[nodes] zero", "non-negative integer"),
    ('[nodes]\n0 = "10.0.0.1"\n', "[nodes] 0", "host:port"),
    ('[nodes]\n0 = "10.0.0.1:99999"\n', "[nodes] 0", "1..65535"),
    ('[nodes]\n0 = "10.0.0.1:http"\n', "[nodes] 0", "1..65535"),
    ('[nodes]\n0 = "fd00::1:4321"\n', "[nodes] 0", "in brackets"),
    ('[nodes]\n0 = "0.0.0.0:4321"\n', "[nodes] 0", "not an address others can dial"),
    ('[nodes]\n0 = 4321\n', "[nodes] 0", "host:port"),
    ('[nodes]\n0 = "10.0.0.1:1"\n1 = "10.0.0.1:1"\n', "[nodes] 1", "also node 0's address"),
    ('[nodes]\n0 = { host = "10.0.0.1" }\n', "[nodes] 0", "unknown key(s) ['host']"),
    ('[nodes]\n0 = { data_dir = "/d" }\n', "[nodes] 0", "missing key 'address'"),
    ('[nodes]\n0 = { address = "10.0.0.1:1", data_dir = 3 }\n', "[nodes] 0 data_dir", "expected a path"),
    ('[nodes\n0 = "x"\n', "", "not TOML"),
])
def test_bad_cluster_file_is_refused_naming_file_key_and_reason(tmp_path, text, key, reason):
    path = write(tmp_path, text)
    with pytest.raises(ClusterFileError) as err:
        cluster_file.load(path)
    message = str(err.value)
    assert message.startswith(str(path)), message
    assert key in message and reason in message, message


def test_missing_cluster_file_names_the_file(tmp_path):
    with pytest.raises(ClusterFileError, match="cannot read the cluster file"):
        cluster_file.load(tmp_path / "nope.toml")


def node_args(**kw):
    base = dict(id=0, data_dir=None, address=None, join=False, peers=None, config=None)
    base.update(kw)
    ns = argparse.Namespace(**base)
    setattr(ns, "cluster.cluster_file", kw.get("cluster"))
    return ns


def test_rafting_node_binds_its_own_entry_and_founds_with_the_files_nodes(tmp_path):
    path = write(tmp_path, '[nodes]\n0 = "10.0.0.1:4321"\n1 = { address = "10.0.0.2:4321", data_dir = "/d/1" }\n'
                           '2 = "10.0.0.3:4321"\n[formation]\nradius = 2.0\n')
    args = node_args(id=1, cluster=str(path))
    settings = load_settings(args)
    assert settings.cluster.agents == 3 and settings.formation.radius == 2.0  # the file's settings tables count
    data_dir, peers = placement(args, settings)
    assert str(data_dir) == "/d/1"
    assert peers == {0: ("10.0.0.1", 4321), 1: ("10.0.0.2", 4321), 2: ("10.0.0.3", 4321)}


def test_a_node_not_in_the_file_must_join_with_its_own_address(tmp_path):
    path = write(tmp_path, '[nodes]\n0 = "10.0.0.1:4321"\n')
    settings = load_settings(node_args(cluster=str(path)))
    with pytest.raises(SettingsError, match=r"node 5 is not in \[nodes\].*--join and --address"):
        placement(node_args(id=5, cluster=str(path), data_dir="/d"), settings)
    data_dir, peers = placement(node_args(id=5, cluster=str(path), data_dir="/d", join=True,
                                          address=("10.0.0.6", 4321)), settings)
    assert peers[5] == ("10.0.0.6", 4321) and peers[0] == ("10.0.0.1", 4321)


def test_founders_must_be_numbered_like_the_formations_agents(tmp_path):
    path = write(tmp_path, '[nodes]\n1 = "10.0.0.1:4321"\n2 = "10.0.0.2:4321"\n')
    with pytest.raises(SettingsError, match=r"must number the founders 0\.\.1"):
        load_settings(node_args(cluster=str(path)))
