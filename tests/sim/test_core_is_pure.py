"""§ sans-I/O: the Raft core imports no clock, socket, file system, event loop
or global random, so the simulator can drive it deterministically."""

import ast
from pathlib import Path

import rafting.raft

CORE = Path(rafting.raft.__file__).parent
FORBIDDEN_MODULES = {"asyncio", "socket", "time", "os", "threading", "select", "selectors", "uvloop", "datetime"}
GLOBAL_RANDOM = {"random", "randint", "randrange", "choice", "shuffle", "uniform", "seed", "sample", "getrandbits"}


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name.split(".")[0], None
        elif isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                yield node.module.split(".")[0], alias.name


def test_core_imports_nothing_that_does_io_or_reads_a_clock():
    offences = []
    for path in sorted(CORE.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for module, name in _imports(tree):
            if module in FORBIDDEN_MODULES:
                offences.append(f"{path.name} imports {module}")
            if module == "random" and name is not None and name != "Random":
                offences.append(f"{path.name} imports random.{name}")
        for node in ast.walk(tree):
            # random.random(), random.choice(...) etc.: the module-level generator.
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id == "random" and node.attr in GLOBAL_RANDOM):
                offences.append(f"{path.name}:{node.lineno} uses random.{node.attr}")
            if isinstance(node, ast.Name) and node.id == "open":
                offences.append(f"{path.name}:{node.lineno} opens a file")
    assert offences == []


def test_the_guard_itself_sees_an_offence(tmp_path):
    bad = "import time\nimport random\nx = random.choice([1])\n"
    tree = ast.parse(bad)
    assert ("time", None) in list(_imports(tree))
    assert any(isinstance(n, ast.Attribute) and n.attr == "choice" for n in ast.walk(tree))


def test_the_core_carries_no_canary_switches():
    """The deliberate bugs the simulator must catch live in rafting/sim/canaries.py
    as subclasses of RaftNode; the core names none of them and takes no switch."""
    import inspect

    from rafting.raft import RaftNode
    from rafting.sim.canaries import CANARIES

    mentions = [f"{path.name} names {name}" for path in sorted(CORE.rglob("*.py"))
                for name in CANARIES if name in path.read_text()]
    assert mentions == []
    assert [p for p in inspect.signature(RaftNode).parameters if p.startswith("_")] == []
