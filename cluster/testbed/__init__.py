"""Clusters a program drives by hand, for the tests and the benchmarks.

  processes.py   `Cluster`: agent processes started one by one on loopback,
                 asked over the admin RPC, stopped by pid; `wait_for`
  namespaces.py  `NetnsCluster`: `rafting-cluster up --netns` always brought
                 down again; `inside` runs a call in a node's namespace

Nothing in the agent or the supervisor imports them.
"""
