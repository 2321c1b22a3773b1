"""Alias kept for scripts: ``python -m rig.supervisor`` runs :mod:`rig.run.supervisor` (the fault campaign (--campaign)).

It imports nothing of ours at module level, so the room graph stays as it is.
"""

import runpy

if __name__ == "__main__":
    runpy.run_module("rig.run.supervisor", run_name="__main__", alter_sys=True)
