"""The deterministic simulator: the Raft core run many times a minute under
one seed, with a fake clock, a fake network and fake (or real) disks.

  world.py      nodes, their disks and the network between them; drives each
                node through the core's Ready contract
  faults.py     one seed's cluster and fault schedule (`run_seed`, `SimOptions`)
  checks.py     Raft's safety properties, checked after every step (`Checker`)
  real_disk.py  a node's disk backed by the real DiskStorage
  canaries.py   deliberate bugs the checks must catch, injected by subclassing
                the core (the core itself carries no test switches)

Used by tests/sim and by `python scripts/simulate.py`.  Nothing in the agent
imports it.
"""
