"""The run log's writer process, the child's side (started by :class:`rig.log.writer_process.WriterProcess`).

It reads frames from its standard input (:mod:`rig.log.writer_process`), writes their records
with the recorder's own encoding code (:meth:`rig.log.recorder.RunRecorder.write_records`) to
the file descriptor it was given, and reports on its standard output. At the CLOSE frame it
finishes the file and reports ``done``; at the end of its input without CLOSE (the loop's
process died) it closes its open chunks into the file and exits, leaving a killed run's log
for ``rig recover``.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time

from rig.errors import RunLogError
from rig.log.recorder import RunRecorder
from rig.log.writer_process import CLOSE, HEAD, INIT, RECORDS_MARKED, unpack


def _read_frame(stream):
    head = stream.read(HEAD.size)
    if len(head) < HEAD.size:
        return None  # the parent has gone (or closed the pipe)
    kind, n, dropped, depth, size = HEAD.unpack(head)
    payload = stream.read(size) if size else b""
    if len(payload) < size:
        return None
    return kind, n, dropped, depth, payload


def _report(word: str, value=None) -> None:
    """One line to the parent; nothing if it has gone (no buffer left for the exit to fail on)."""
    line = word if value is None else f"{word} {json.dumps(value)}"
    try:
        os.write(sys.stdout.fileno(), (line + "\n").encode("utf-8"))
    except OSError:
        pass  # the parent has died: its pipe is closed; the file is what matters now


def main(fd: int) -> int:
    """Write one run log to the open file descriptor `fd` from the frames on standard input
    (:func:`serve`); any unexpected failure is reported in one line, never a traceback.

    Returns
    -------
    int
        The exit code: 0 when the file was finished or left for recovery, 1 when it failed.
    """
    try:
        return serve(fd)
    except Exception as e:  # noqa: BLE001 - a bug or a broken frame: the parent reports it in one line
        _report("error", f"the writer process failed: {type(e).__name__}: {e}")
        return 1


def serve(fd: int) -> int:
    """Write one run log to the open file descriptor `fd` from the frames on standard input.

    Returns
    -------
    int
        The exit code: 0 when the file was finished or left for recovery, 1 when it could not
        be set up (the error is reported first).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent ends the run; its EOF ends this
    stdin = sys.stdin.buffer
    frame = _read_frame(stdin)
    if frame is None or frame[0] != INIT:
        _report("error", "the writer process received no INIT frame")
        return 1
    init = unpack(INIT, frame[4])
    try:
        rec = RunRecorder.for_writer_process(os.fdopen(fd, "wb"), **init)
    except (OSError, RunLogError) as e:
        _report("error", str(e))
        return 1
    start_cpu_s = time.process_time()  # the interpreter's start and the imports
    _report("ready")
    error = None
    flushed_at = rec.flush_mark()
    while True:
        frame = _read_frame(stdin)
        if frame is None:  # no CLOSE: the loop's process died; keep what was received
            try:
                rec.flush_file()
            except OSError:
                pass
            return 0
        kind, n, dropped, depth, payload = frame
        if kind == CLOSE:
            rec.write_records([], dropped, depth)  # the parent's final counters (writes nothing)
            if error is None:
                try:
                    rec.finish_file()
                except OSError as e:
                    error = str(e)
            _report("done", {"written_records": rec.written_count, "dropped_by_writer": rec.dropped_count - dropped,
                             "encode_errors": rec.encode_errors, "first_encode_error": rec.first_encode_error,
                             "error": error, "cpu_s": time.process_time(), "start_cpu_s": start_cpu_s})
            return 0
        if error is not None:
            rec.discard(n)
            continue
        try:
            rec.write_records(unpack(kind, payload), dropped, depth, kind == RECORDS_MARKED)
        except Exception as e:  # noqa: BLE001 - the disk is full, ...: the parent reports it in one line
            error = str(e)
            _report("error", error)
            continue
        if rec.flush_mark() != flushed_at:  # chunks closed into the file: the parent's count if this process dies
            flushed_at = rec.flush_mark()
            _report("written", {"written_records": rec.written_count, "dropped_by_writer": rec.dropped_count - dropped,
                                "encode_errors": rec.encode_errors, "first_encode_error": rec.first_encode_error})
