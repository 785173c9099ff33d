"""Clusters a program drives by hand, for the tests and the benchmarks.

  base.py        `Testbed`: the run directory on free loopback ports, the
                 admin RPC, the nodes' files; `wait_for`
  processes.py   `Cluster`: agent processes started one by one on loopback,
                 stopped by pid
  inprocess.py   `InProcessCluster`: agent nodes on one event loop in the
                 caller's process, over real TCP and real disks; crashed by
                 cancelling, restarted on their disks
  namespaces.py  `NetnsCluster`: `rafting-cluster up --netns` always brought
                 down again; `inside` runs a call in a node's namespace

Nothing in the agent or the supervisor imports them.
"""
