"""The core passes mypy --strict, in the default test run (issue 12): its
rooms call each other only through the doors declared in
`rafting.raft.state.NodeState`, so a room that starts to lean on another's
details, or a change that breaks a type, fails here.  Beyond the core, the
modules in BEYOND_THE_CORE are held to the same standard."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# As far as --strict goes cleanly today (issue 12): what passes is held to it.
BEYOND_THE_CORE = [
    "rafting/raft_wire.py", "rafting/aio.py", "rafting/abstention.py", "rafting/sim/crash_states",
    "rafting/net/packing.py", "rafting/net/handshake.py", "rafting/net/connection.py", "rafting/net/framing.py",
    "rafting/net/errors.py", "rafting/net/link_model.py",
    "rafting/storage/atomic.py", "rafting/storage/framing.py", "rafting/storage/hard_state.py",
    "rafting/storage/errors.py",
    "rafting/formation/polygon.py", "rafting/formation/reference.py",
]

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("mypy") is None,
    reason="mypy is not installed: the README's setup (pip install -e '.[test]') installs it")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("mypy_cache")


def _mypy(cache: Path, *targets: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--cache-dir", str(cache), "--no-error-summary", *targets],
        cwd=cwd, capture_output=True, text=True, timeout=600)


def test_the_core_passes_mypy_strict(cache):
    out = _mypy(cache, "rafting/raft")
    assert out.returncode == 0, f"mypy --strict rafting/raft:\n{out.stdout}{out.stderr}"


def test_the_modules_beside_the_core_pass_mypy_strict(cache):
    # Their imports are read for types but judged only where they are listed
    # (the storage and net packages' __init__ pull in modules not held to it yet).
    out = _mypy(cache, "--follow-imports=silent", *BEYOND_THE_CORE)
    assert out.returncode == 0, f"mypy --strict {' '.join(BEYOND_THE_CORE)}:\n{out.stdout}{out.stderr}"


def test_the_check_fails_on_a_type_error(cache, tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f(x: int) -> str:\n    return x\n")
    out = _mypy(cache, str(bad), cwd=tmp_path)
    assert out.returncode != 0 and "Incompatible return value" in out.stdout
