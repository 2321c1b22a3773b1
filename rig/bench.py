"""Alias kept for scripts: ``python -m rig.bench`` runs :mod:`rig.studies.bench` (rig bench).

It imports nothing of ours at module level, so the room graph stays as it is.
"""

import runpy

if __name__ == "__main__":
    runpy.run_module("rig.studies.bench", run_name="__main__", alter_sys=True)
