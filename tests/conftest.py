"""Shared by every test folder: the peers and fakes in tests/ (independent_crc, nidaqmx_fake,
sweep_reference) are importable by name from the tests beside each room's code."""

import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))
