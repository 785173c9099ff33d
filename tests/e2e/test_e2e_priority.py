"""A learner yields the CPU to the voters: nice 19 for the process and, where
Linux's autogroup scheduling is on, for its session too -- every node leads
a session of its own, and without the session's nice the process's own
would weigh against nothing (rafting/agent/node.py, set_session_nice)."""

from pathlib import Path


def _nice(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[16])  # field 19 of stat(5), counted after the command name


def _session_nice(pid: int) -> int | None:
    try:
        text = Path(f"/proc/{pid}/autogroup").read_text()  # "/autogroup-123 nice 19"
    except FileNotFoundError:
        return None
    return int(text.split()[-1])


def test_learners_run_at_nice_19_in_sessions_of_their_own_the_voter_does_not(cluster):
    c = cluster(3, cluster={"voters": 1})
    c.start()
    c.wait_leader()
    c.wait_until(lambda: all(_nice(c.pid(i)) == 19 for i in (1, 2)), "the learners to lower their priority")
    assert _nice(c.pid(0)) == 0
    sessions = {i: _session_nice(c.pid(i)) for i in c.ids}
    if sessions[0] is not None:  # autogroup scheduling is there to be told
        assert sessions == {0: 0, 1: 19, 2: 19}


def test_a_learner_lowers_its_priority_as_soon_as_its_node_is_opened(tmp_path):
    """Before it listens or dials anyone: a hundred processes starting at once
    at the voters' priority starved the voters into a second election."""
    import os
    import subprocess
    import sys

    script = (
        "import os, sys\n"
        "from rafting import node_cli\n"
        "from rafting.agent.build import open_node\n"
        "args = node_cli.build_parser().parse_args(['--id', '2', '--agents', '3', '--voters', '1'])\n"
        "node = open_node(2, node_cli.load_settings(args), __import__('pathlib').Path(sys.argv[1]), 't',\n"
        "                 founders={}, join=False, started=0.0, stop=lambda code: None, owns_process=True)\n"
        "print(os.getpriority(os.PRIO_PROCESS, 0))\n"
    )
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "2")], capture_output=True, text=True,
                          timeout=60, start_new_session=True, cwd=Path(__file__).resolve().parents[2],
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    assert done.returncode == 0, done.stderr
    assert int(done.stdout.split()[-1]) == 19
