"""`up` and `run` refuse a user's law that cannot be loaded before any process starts (issue 19)."""

from __future__ import annotations

from cluster.testbed.processes import cli


def test_up_with_a_law_that_cannot_be_loaded_is_refused_before_anything_starts(tmp_path):
    done = cli("up", "--agents", 3, "--law", "no_such_law_module:f", "--run-dir", tmp_path / "run", check=False)
    assert done.returncode != 0
    assert "cannot find the law's module 'no_such_law_module'" in done.stderr
    assert not (tmp_path / "run").exists()


def test_a_law_that_is_no_name_is_refused_as_a_setting(tmp_path):
    done = cli("up", "--agents", 3, "--law", "a b:f", "--run-dir", tmp_path / "run", check=False)
    assert done.returncode != 0 and 'package.module:function' in done.stderr
