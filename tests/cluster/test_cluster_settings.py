"""Settings live once (STYLE.md 8): every field of every table of
rafting/settings.py is a key of its TOML table and an option of both
programs, milliseconds become ticks in one place, and a bad key or value is
one clear line naming the key and the file."""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from cluster import scenario
from cluster.cli.registry import build_parser
from rafting import node_cli
from rafting.net import NetSettings
from rafting.options import field_help, from_options, option_name
from rafting.raft import RaftSettings
from rafting.settings import PARTS, SETTINGS_TABLES, RaftTable, Settings, SettingsError

REPO = Path(__file__).resolve().parents[2]


def _up_parser() -> argparse.ArgumentParser:
    verbs = next(a for a in build_parser("x\n\ny")._actions if isinstance(a, argparse._SubParsersAction))
    return verbs.choices["up"]


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {flag: action for action in parser._actions for flag in action.option_strings}


@pytest.mark.parametrize("program", ["rafting-node", "rafting-cluster"])
def test_every_field_of_every_table_is_an_option_with_its_docstring_as_help(program):
    options = _options(node_cli.build_parser() if program == "rafting-node" else _up_parser())
    for table, cls in PARTS.items():
        helps = field_help(cls)
        for f in dataclasses.fields(cls):
            flag = option_name(f.name)
            if f.metadata.get("only", program) != program or f.metadata.get("option") is False:
                assert flag not in options, flag  # another program's, or a file's only ([[links.pair]])
                continue
            assert flag in options, (program, table, flag)
            assert helps[f.name] and options[flag].help.startswith(helps[f.name]), flag
            assert options[flag].dest == f"{table}.{f.name}"


def test_the_raft_table_is_the_cores_settings_field_by_field_in_milliseconds():
    table = {f.name for f in dataclasses.fields(RaftTable)}
    for f in dataclasses.fields(RaftSettings):
        name = f.name.replace("_ticks", "") + "_ms" if "_ticks" in f.name else f.name
        assert name in table, name
    assert Settings().raft.in_ticks() == RaftSettings()  # one set of defaults: the core's, at 10 ms a tick
    assert RaftTable(tick_ms=5.0, heartbeat_ms=22.0).in_ticks().heartbeat_ticks == 4  # rounded to whole ticks
    assert RaftTable(tick_ms=100.0, heartbeat_ms=20.0, election_min_ms=300.0,
                     election_max_ms=600.0).in_ticks().heartbeat_ticks == 1  # at least one


def test_snapshot_entries_is_the_2000_that_rafting_cluster_up_always_ran_with():
    # Before [raft], `up` passed [cluster] snapshot_entries = 2000 over the core's 8192.
    assert RaftSettings().snapshot_entries == Settings().raft.in_ticks().snapshot_entries == 2000


def test_raft_and_net_tables_of_a_settings_file_reach_the_core_and_the_transport(tmp_path):
    path = tmp_path / "cluster.toml"
    path.write_text("[raft]\ntick_ms = 5\nheartbeat_ms = 20\npre_vote = false\nsnapshot_entries = 99\n"
                    "[net]\nconnect_timeout = 0.5\nqueue_messages = 7\n")
    settings = Settings.from_file(path).validate()
    core = settings.raft.in_ticks()
    assert (core.heartbeat_ticks, core.election_ticks_min, core.pre_vote, core.snapshot_entries) == (4, 30, False, 99)
    assert settings.net == NetSettings(connect_timeout=0.5, queue_messages=7)
    assert Settings.from_dict(settings.to_dict()) == settings  # what a run's cluster.toml holds reads back the same


def test_options_of_the_node_command_line_reach_raft_settings_over_the_file(tmp_path):
    path = tmp_path / "cluster.toml"
    path.write_text("[raft]\nheartbeat_ms = 30\n[net]\nmax_frame_size = 33554432\n")
    args = node_cli.build_parser().parse_args(
        ["--id", "0", "--config", str(path), "--heartbeat-ms", "20", "--no-check-quorum", "--backoff-max", "0.5"])
    settings = node_cli.load_settings(args)
    assert settings.raft.in_ticks().heartbeat_ticks == 2 and settings.raft.in_ticks().check_quorum is False
    assert settings.net.backoff_max == 0.5 and settings.net.max_frame_size == 33554432  # the file's, kept


def test_files_from_before_the_raft_table_read_as_they_did():
    old = Settings.from_dict({"cluster": {"agents": 3, "snapshot_entries": 15, "max_entry_bytes": 4096},
                              "timing": {"tick_ms": 5.0, "heartbeat_ms": 25.0}})
    assert old.raft == RaftTable(tick_ms=5.0, heartbeat_ms=25.0, snapshot_entries=15, max_entry_bytes=4096)
    assert "[timing]" not in old.to_toml() and "snapshot_entries = 15" in old.to_toml()


@pytest.mark.parametrize("data, message", [
    ({"raft": {"heartbeat_ms": "fast"}}, "f.toml [raft] heartbeat_ms: expected float, got 'fast'"),
    ({"raft": {"heartbeat": 50}}, "f.toml [raft]: unknown key(s) ['heartbeat']"),
    ({"net": {"queue_messages": 0}}, "f.toml [net]: queue_messages and queue_bytes must be >= 1"),
    ({"net": {"connect_timeout": True}}, "f.toml [net] connect_timeout: expected float"),
    ({"timing": {"heartbeat_ms": 50}, "raft": {"heartbeat_ms": 40}}, "f.toml: heartbeat_ms is given in both [timing] "
                                                                      "and [raft]"),
    ({"timing": {"pre_vote": False}}, "f.toml [timing]: unknown key(s) ['pre_vote']"),
    ({"rafts": {}}, "f.toml: unknown table(s) ['rafts']"),
])
def test_a_bad_key_or_value_names_the_file_table_and_key(data, message):
    with pytest.raises(SettingsError) as exc:
        Settings.from_dict(data, "f.toml")
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


@pytest.mark.parametrize("raft, net, message", [
    ({"heartbeat_ms": 200.0}, {}, "[raft] need 0 < heartbeat_ticks < election_ticks_min"),
    ({"election_max_ms": -1.0}, {}, "[raft] election_max_ms must be > 0 milliseconds"),
    ({"snapshot_entries": 0}, {}, "[raft] snapshot_entries must be >= 1"),
    ({}, {"max_frame_size": 1 << 20}, "max_entry_bytes must be in [1, "),
])
def test_values_that_cannot_work_together_are_refused_by_name(raft, net, message):
    settings = Settings(raft=RaftTable(**raft), net=NetSettings(**net))
    with pytest.raises(SettingsError) as exc:
        settings.validate()
    assert message in str(exc.value) and "\n" not in str(exc.value)
    if "heartbeat" in message:
        assert "heartbeat_ms 200" in str(exc.value)  # in the user's units too


def test_a_bad_node_setting_in_the_file_names_the_file(tmp_path):
    path = tmp_path / "cluster.toml"
    path.write_text("[raft]\nheartbeat_ms = 500\n")
    args = node_cli.build_parser().parse_args(["--id", "0", "--config", str(path)])
    with pytest.raises(SettingsError, match=rf"^{path}: \[raft\] need 0 < heartbeat_ticks"):
        node_cli.load_settings(args)
    fixed = node_cli.build_parser().parse_args(["--id", "0", "--config", str(path), "--heartbeat-ms", "50"])
    assert node_cli.load_settings(fixed).raft.heartbeat_ms == 50.0  # an option can mend the file


def test_an_option_a_table_refuses_is_a_settings_error_naming_the_option():
    args = node_cli.build_parser().parse_args(["--id", "0", "--backoff-min", "2", "--backoff-max", "1"])
    with pytest.raises(SettingsError, match=r"^the command line \(--backoff-min, --backoff-max\): need 0 < backoff_min"):
        from_options(args)


def test_scenario_files_take_raft_and_net_tables_and_name_a_bad_key(tmp_path):
    head = '[scenario]\nname = "x"\nframes = 10\n'
    good = scenario.parse({"scenario": {"name": "x", "frames": 10}, "raft": {"heartbeat_ms": 40.0},
                           "net": {"handshake_timeout": 3.0}}, "x.toml")
    assert good.settings.raft.in_ticks().heartbeat_ticks == 4 and good.settings.net.handshake_timeout == 3.0
    path = tmp_path / "bad.toml"
    path.write_text(head + "[net]\nhandshake_timeout = \"3 s\"\n")
    with pytest.raises(scenario.ScenarioError, match=rf"^{path} \[net\] handshake_timeout: expected float"):
        scenario.load(path)


def test_up_refuses_a_bad_net_option_with_one_line_and_exit_2(tmp_path):
    done = subprocess.run([sys.executable, "-m", "cluster.cli", "up", "--queue-messages", "0",
                           "--run-dir", str(tmp_path / "run")], capture_output=True, text=True, timeout=120,
                          env=os.environ | {"PYTHONPATH": str(REPO)})
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == ("rafting-cluster: the command line (--queue-messages): queue_messages and "
                                   "queue_bytes must be >= 1, got 0, 67108864")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("doc", ["README.md", "docs/deploy.md"])
def test_the_settings_tables_the_docs_show_are_read_as_written(doc):
    blocks = re.findall(r"```toml\n(.*?)```", (REPO / doc).read_text(), re.S)
    assert blocks
    for block in blocks:
        data = tomllib.loads(block)
        Settings.from_dict({k: v for k, v in data.items() if k in SETTINGS_TABLES}, doc).validate()
