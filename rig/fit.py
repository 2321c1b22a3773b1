"""Alias kept for scripts: ``python -m rig.fit`` runs :mod:`rig.studies.fit` (the fit).

It imports nothing of ours at module level, so the room graph stays as it is.
"""

import runpy

if __name__ == "__main__":
    runpy.run_module("rig.studies.fit", run_name="__main__", alter_sys=True)
