"""The run log's writer process, the parent's side: the pipe that carries a run's records to a
child process, which encodes, compresses and writes the MCAP file (``log.writer: process``,
docs/run-log-format.md, section *The writer process*).

The loop thread still only appends each record to the recorder's queue
(:meth:`rig.log.recorder.RunRecorder.write`). A feeder thread in the loop's process takes what
is queued and packs it into one frame with :mod:`marshal` (plain values only: no code runs when
the child reads it): a JSON channel's record as the JSON text the recorder writes for it
(``orjson``, the one encoding step left in the loop's process), any other record (the DAQ
blocks, the binary status channels, the summary) as its values, after a type check (``orjson``
without its numpy option refuses numpy values, bytes and float subclasses, which marshal would
write as raw bytes; those records are converted to plain values first,
:meth:`rig.log.recorder.RunRecorder.packable`; a record marshal refuses, e.g. one holding an
enum, a dict subclass or a datetime, is converted as the writer's encoders see it, and a record
the feeder cannot encode goes as its error message, counted by the child as the thread counts
it). The feeder writes the frame to the child's
standard input; the child (:mod:`rig.log.writer_child`) writes the records with the recorder's
own code (protobuf, MCAP records, zstd, CRC-32), so the file is the one the in-thread writer
writes, byte for byte. The pipe's ``write`` waits without the interpreter lock.

Frames (parent -> child, standard input): a head ``<BIQQI`` (kind, records, records dropped by
the caller so far, the queue's largest depth so far, payload bytes) and the payload. Kinds:
``INIT`` (a dict: how to set the file up), ``RECORDS`` (a list of ``(topic, time_s, record
or its JSON bytes)``), ``RECORDS_MARKED`` (the same, some records being the feeder's error
messages, str), ``CLOSE`` (no payload: finish the file). Reports (child -> parent, standard
output): one line each, ``ready``, ``error <JSON text>``, ``written <JSON object>`` (its
counters, after each chunk flush: the parent's counts if the child dies) or ``done <JSON
object>``. The child never prints a traceback: a failure to start is an ``error`` line too.

When the loop's process dies (SIGKILL), the child reads what is left in the pipe, closes its
open chunks into the file, and exits without the summary: the file is then a killed run's,
for ``rig recover``, with every complete frame the pipe held (a frame cut by the kill is
discarded whole). When the child stops reading (it was stopped, its disk hangs), the
recorder's close waits :data:`END_TIMEOUT_S` for its feeder, then kills the child.
"""

from __future__ import annotations

import json
import os
import marshal
import struct
import subprocess
import sys
import threading

try:  # POSIX only: the pipe's size (Linux F_SETPIPE_SZ)
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None

HEAD = struct.Struct("<BIQQI")
"""Frame head: kind, number of records, records dropped by the caller, largest queue depth, payload bytes."""

INIT, RECORDS, CLOSE, RECORDS_MARKED = 1, 3, 4, 5

START_TIMEOUT_S = 120.0
"""How long the recorder waits for the child to have written the file's header, s (a loaded
2-core machine takes 0.5-3 s to start an interpreter and import numpy)."""

END_TIMEOUT_S = 120.0
"""How long :meth:`WriterProcess.close` waits for the child to finish the file, s."""

PIPE_BYTES = 1 << 20
"""The pipe's capacity asked for (Linux ``F_SETPIPE_SZ``), bytes: about a second of records."""

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# the child's bootstrap: a failure to start (an import, a bad argument) is one ``error`` line, no traceback
_CHILD = """import sys
try:
    sys.path.insert(0, sys.argv[1])
    from rig.log.writer_child import main
    fd = int(sys.argv[2])
except BaseException as e:
    import json
    sys.stdout.write("error " + json.dumps(f"the writer process cannot start: {type(e).__name__}: {e}") + "\\n")
    sys.stdout.flush()
    sys.exit(1)
sys.exit(main(fd))
"""


def pack(kind: int, items, dropped_by_caller: int = 0, max_queue_depth: int = 0) -> bytes:
    """One frame: `items` (a list of records, or the INIT dict; None for CLOSE) packed for the child.

    Parameters
    ----------
    kind : int
        ``INIT``, ``RECORDS``, ``RECORDS_MARKED`` (some records are the feeder's error
        messages, str) or ``CLOSE``.
    items : list or dict or None
        The records ``(topic, time_s, record or its JSON bytes or an error message)``, the
        INIT dict, or None (CLOSE).
    dropped_by_caller : int
        Records the recorder's ``write`` dropped so far.
    max_queue_depth : int
        The recorder queue's largest depth so far, records.

    Returns
    -------
    bytes
        Head and payload.

    Raises
    ------
    ValueError
        A value marshal cannot write (the caller packs record by record then).
    """
    n = len(items) if isinstance(items, list) else 0
    payload = b"" if kind == CLOSE else marshal.dumps(items)
    return HEAD.pack(kind, n, dropped_by_caller, max_queue_depth, len(payload)) + payload


def unpack(kind: int, payload: bytes):
    """The items of a frame's payload (see :func:`pack`).

    Parameters
    ----------
    kind : int
        The frame's kind (its head's first field).
    payload : bytes
        The frame's payload.

    Returns
    -------
    list or dict or None
        The records (RECORDS, RECORDS_MARKED), the INIT dict, or None (CLOSE).
    """
    if kind in (RECORDS, RECORDS_MARKED, INIT):
        return marshal.loads(payload)
    return None


class WriterProcess:
    """The child process that writes one run log, seen from the loop's process.

    Parameters
    ----------
    fd : int
        The run log's file descriptor, opened by the caller (the child writes through its copy;
        the caller may close its own once :meth:`start` returned).
    init : dict
        How the child sets the file up (:func:`rig.log.writer_child.main` reads it).
    on_error : callable
        Called with the child's error text (str) from the listening thread when the child
        reports a failure or dies before the end.

    Notes
    -----
    The child runs in a session of its own (``start_new_session``): a Ctrl-C in the terminal
    reaches the loop's process only, which ends the run and then closes the log.
    """

    def __init__(self, fd: int, init: dict, on_error):
        self._on_error = on_error
        self._ready = threading.Event()
        self._done = threading.Event()
        self.result: dict | None = None
        """The child's final report (``done``), once :meth:`close` has returned."""
        self.start_error: str | None = None
        self.progress = {"written_records": 0, "dropped_by_writer": 0, "encode_errors": 0, "first_encode_error": None}
        """The child's last progress report (``written``, at each of its chunk flushes)."""
        self.end_timeout_s = END_TIMEOUT_S
        """How long :meth:`close` (and the recorder's wait for its feeder) waits, s."""
        self._killed = False
        self._proc = subprocess.Popen([sys.executable, "-c", _CHILD, _ROOT, str(fd)], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, pass_fds=(fd,), start_new_session=True, close_fds=True)
        self._out = self._proc.stdin.fileno()
        try:  # a larger pipe rides out the child's stalls on a loaded machine (Linux only)
            fcntl.fcntl(self._out, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        except (AttributeError, OSError):
            pass
        self._listener = threading.Thread(target=self._listen, name="RunRecorder(writer process)", daemon=True)
        self._listener.start()
        try:
            self.send(pack(INIT, init))
        except OSError:
            pass  # the listener reports the child's end
        if not self._ready.wait(START_TIMEOUT_S) and self.start_error is None:
            self.start_error = f"the writer process did not start within {START_TIMEOUT_S:g} s"
        if self.start_error is not None:
            self.kill()
            self._release()

    def _release(self) -> None:
        """Close the pipes once the listener has ended (the child has gone): no descriptor or thread is left."""
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        self._listener.join(self.end_timeout_s)
        if not self._listener.is_alive():  # never under the listener's read
            self._proc.stdout.close()

    @property
    def pid(self) -> int:
        """The child's process id."""
        return self._proc.pid

    def send(self, frame: bytes) -> None:
        """Write one frame to the child (waits, without the interpreter lock, while the pipe is full).

        Raises
        ------
        OSError
            The child has gone (``BrokenPipeError``).
        """
        view = memoryview(frame)
        while view:
            view = view[os.write(self._out, view):]

    def _listen(self) -> None:
        stdout = self._proc.stdout
        for line in stdout:
            word, _, rest = line.decode("utf-8", "replace").rstrip("\n").partition(" ")
            if word == "ready":
                self._ready.set()
            elif word == "error":
                message = json.loads(rest)
                if not self._ready.is_set():
                    self.start_error = message
                    self._ready.set()
                else:
                    self._on_error(message)
            elif word == "written":
                self.progress = json.loads(rest)
            elif word == "done":
                self.result = json.loads(rest)
        code = self._proc.wait()
        if not self._ready.is_set():
            self.start_error = self.start_error or f"the writer process exited at start (code {code})"
            self._ready.set()
        elif self.result is None and not self._killed:  # (a kill has reported its reason)
            self._on_error(f"the writer process ended unexpectedly (code {code})")
        self._done.set()

    def close(self) -> dict | None:
        """Ask the child to finish the file (after what was sent) and wait for it, at most
        :attr:`end_timeout_s` (then it is killed); close the pipes.

        Returns
        -------
        dict or None
            The child's final report (``done``), or None if it ended without one.
        """
        try:
            self._proc.stdin.close()  # EOF after the CLOSE frame the caller sent
        except OSError:
            pass
        if not self._done.wait(self.end_timeout_s):
            self._on_error(f"the writer process did not finish the log within {self.end_timeout_s:g} s")
            self.kill()
        self._release()
        return self.result

    def kill(self) -> None:
        """End the child at once (the file is left as a killed run's)."""
        self._killed = True
        try:
            self._proc.kill()
        except OSError:
            pass
        self._proc.wait()
