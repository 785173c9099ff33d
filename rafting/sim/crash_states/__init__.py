"""A crash-state explorer for the real storage, in the spirit of ALICE
(Pillai et al., OSDI 2014) and CrashMonkey (Mohan et al., OSDI 2018):
crash states are enumerated, not hoped for.

  recorder.py   runs DiskStorage for real and records every file-system
                operation it issues (`Recorder`)
  states.py     the crash model, and the bounded family of on-disk states
                it allows at every crash point (`crash_states`, `Model`)
  oracle.py     what must hold after recovering any of them (`check`)
  workloads.py  small workloads through the dangerous windows, driven by
                `store.persist(ready)` as the agent does, with the ledger of
                what the node promised (`WORKLOADS`, `random_workload`)
  explorer.py   all of it together (`explore`, `Report`)

Used by tests/storage/test_crash_states.py and scripts/explore_crashes.py.
Nothing in the agent imports it.
"""

from .explorer import Report, Violation, explore
from .states import Model
from .workloads import WORKLOADS, Workload, random_workload

__all__ = ["Model", "Report", "Violation", "WORKLOADS", "Workload", "explore", "random_workload"]
