"""Alias kept for scripts: ``python -m rig.supervisor`` runs :mod:`rig.studies.campaign` (the fault campaign (--campaign)).

It imports nothing of ours at module level, so the room graph stays as it is.
"""

import runpy

if __name__ == "__main__":
    runpy.run_module("rig.studies.campaign", run_name="__main__", alter_sys=True)
