"""Ctrl-C or SIGTERM early in ``rig``'s life (issue 13): before, a SIGINT 50 ms after the start
gave a traceback from the middle of an import (or CPython's "Fatal Python error") and a SIGTERM
killed it (-15). Now, from the moment the program's first handlers are in place (before the
imports that take time), every interrupt ends in exactly one line on stderr and exit 130.

The moment is read from the kernel (``SigCgt`` in /proc: SIGTERM is caught), not guessed from a
delay, so the test does not depend on the machine's speed or load. What comes before it (the
interpreter's own start and its ``site`` import, some 20-50 ms before any rig code runs) is
CPython's and out of reach."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc (Linux)")

ENTRIES = {"rig.cli": [sys.executable, "-m", "rig.cli"],  # the console script's module (rig.cli.program)
           "rig.cli.main": [sys.executable, "-m", "rig.cli.main"]}
DELAYS_S = (0.0, 0.3)


def _catches_sigterm(pid: int) -> bool:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)))
    except FileNotFoundError:
        return False
    return False


def test_an_early_interrupt_is_one_line_and_exit_130(tmp_path):
    runs = []
    for entry, command in ENTRIES.items():
        for sig in (signal.SIGINT, signal.SIGTERM):
            for delay_s in DELAYS_S:
                out = tmp_path / f"{entry}-{sig.name}-{delay_s}.mcap"
                proc = subprocess.Popen([*command, "run", "sine", "--case", "fixed", "--out", str(out)],
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                runs.append([entry, sig, delay_s, proc, None])
    deadline = time.monotonic() + 300
    for run in runs:  # wait until each child's first handlers are in place
        proc = run[3]
        while not _catches_sigterm(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.002)
        run[4] = time.monotonic()
    pending = list(runs)
    while pending:  # each gets its signal its delay after that moment
        now = time.monotonic()
        for run in [r for r in pending if now >= r[4] + r[2]]:
            run[3].send_signal(run[1])
            pending.remove(run)
        time.sleep(0.002)
    outcomes = []
    for entry, sig, delay_s, proc, _ in runs:
        out, err = proc.communicate(timeout=300)
        lines = err.strip().splitlines()
        outcomes.append((entry, sig.name, delay_s, proc.returncode, len(lines), lines[:1]))
    for entry, name, delay_s, code, n_lines, first in outcomes:
        assert code == 130 and n_lines == 1 and first[0].startswith("rig: interrupted"), outcomes


#: Run in a child: note the SIGINT and SIGTERM handlers at the moment numpy (the first slow
#: import) starts to load, then start the program.
PROBE = """
import signal, sys
class Probe:
    seen = None
    def find_spec(self, name, path=None, target=None):
        if name == "numpy" and Probe.seen is None:
            Probe.seen = [getattr(signal.getsignal(s), "__qualname__", repr(signal.getsignal(s)))
                          for s in (signal.SIGINT, signal.SIGTERM)]
            print("handlers at numpy:", *Probe.seen, file=sys.stderr, flush=True)
        return None
sys.meta_path.insert(0, Probe())
sys.argv = ["rig", "--help"]
import runpy
runpy.run_module(sys.argv_module, run_name="__main__")
"""


@pytest.mark.parametrize("module", ["rig.cli", "rig.cli.main"])
def test_the_early_handlers_are_in_place_before_the_slow_imports(module):
    code = PROBE.replace("sys.argv_module", repr(module))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "handlers at numpy: _exit_at_once _exit_at_once" in done.stderr
