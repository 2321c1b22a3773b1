"""Shared by every test folder: the peers and fakes in tests/ (independent_crc, nidaqmx_fake,
sweep_reference) are importable by name from the tests beside each room's code; hypothesis runs
without its per-example deadline (a loaded 2-core machine makes an example slow, never wrong)."""

import sys
from pathlib import Path

from hypothesis import settings

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

settings.register_profile("rig", deadline=None)
settings.load_profile("rig")
