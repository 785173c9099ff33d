"""The core owns its one byte form (a CONFIG entry's data) and imports no
msgpack, not even through another module: the wire codec lives outside it
(rafting/raft_wire.py)."""

import subprocess
import sys

PROBE = "import sys, rafting.raft, rafting.raft.codec; print(sorted(m for m in sys.modules if 'msgpack' in m))"


def test_importing_the_core_loads_no_msgpack():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_probe_sees_msgpack_when_the_wire_codec_is_loaded():
    probe = PROBE.replace("rafting.raft.codec", "rafting.raft_wire")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "'msgpack'" in out.stdout
