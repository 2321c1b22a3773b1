"""The ``rig`` program's first signal handlers: Ctrl-C or SIGTERM while the program is still
starting (importing numpy, numba, ...) or already ending exits at once with one line on stderr
and exit code 130, instead of a traceback from the middle of an import or a death by the
signal (-15).

Imports nothing of ours and nothing slow: it is the first thing the program runs
(:mod:`rig.cli.program`, ``python -m rig.cli.main``). :func:`rig.cli.main.main` installs the
handlers that stop a run safely while a command runs, and puts these back when it returns.
"""

from __future__ import annotations

import os
import signal
import threading

#: Exit code of an interrupted program (the CLI's, :mod:`rig.cli.args` takes it from here).
EXIT_INTERRUPTED = 130
_MESSAGE = {signal.SIGINT: b"rig: interrupted (Ctrl-C) before the command started or after it ended\n",
            signal.SIGTERM: b"rig: interrupted (SIGTERM) before the command started or after it ended\n"}


def _exit_at_once(signum, frame) -> None:
    """Nothing has started (or everything has ended): one line, exit 130, no clean-up to do."""
    os.write(2, _MESSAGE.get(signum, b"rig: interrupted\n"))
    os._exit(EXIT_INTERRUPTED)


def install_early_exit() -> None:
    """Make SIGINT and SIGTERM exit at once with one line and code 130 (main thread only)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _exit_at_once)
        signal.signal(signal.SIGTERM, _exit_at_once)
