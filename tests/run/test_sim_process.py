"""The simulated rig in a process of its own (sim.process, sim_backend/rig_process.py): a
wall-clock run's drivers talk to it over a socket bus, its DAQ blocks and the plant's truth
cross, fixtures cross, its errors come back as the in-process rig's, it ends with the run and
when the run's process is killed. Nothing here depends on the machine's speed: conditions with
generous deadlines, never lateness."""

import signal
import socket
import subprocess
import sys
import textwrap
import time
from collections import deque
from pathlib import Path

import can
import numpy as np
import pytest

import rig.run.backend_sim

from rig.cli.main import main
from rig.config import load_config
from rig.errors import BackendUnavailable, RigConfigError
from rig.log.reader import RunLog
from rig.run.backend_sim import SimBackend
from rig.run.runner import run_experiment
from rig.studies.bench import _Context, _paced_run
from drivers.can_bus import LOCAL_INTERFACE, SocketBus, drain, open_bus, pack_packet
from sim_backend.rig_process import (_START, STEP_HEADER, ForwardedDaq, RigProcess, RigProcessError,
                                     RigProcessSettings, _Child, max_ahead_for)

REPO = Path(__file__).resolve().parents[2]
#: a loaded machine delays either process: the test is about what crosses, so the supervisor
#: only indicates late ticks and stale statuses, and the devices wait long for commands
LOADED = {
    "safety": {"latch_faults": False,
               "limits": {"loop_lateness_s": {"soft": 1.0, "hard": 5.0, "debounce_samples": 1,
                                              "hard_action": "indicate"}},
               "loop": {"max_consecutive_overruns": 100000, "overrun_action": "indicate"},
               "devices": {"stale_action": "indicate"}},
    "devices": {"road_motor": {"command_timeout_s": 5.0}, "control_strut": {"command_timeout_s": 5.0}},
}


def _config(**sim):
    return load_config(overrides={**LOADED, "sim": {"realtime": True, **sim}})


def _gone(pid: int) -> bool:
    """The process no longer runs (a zombie waiting for a reaper counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def _until(condition, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def test_the_process_key_picks_the_split_for_wall_clock_runs_only():
    assert _config().sim.separate_process
    assert not _config(process="inline").sim.separate_process
    assert not load_config().sim.separate_process  # virtual clock: in-process, as before
    with pytest.raises(RigConfigError, match="sim.process: separate needs sim.realtime: true"):
        load_config(overrides={"sim": {"process": "separate"}})


def test_the_child_steps_on_the_wall_clock_and_its_blocks_truth_and_fixtures_cross():
    backend = SimBackend(_config(model="two_dof"))
    with pytest.raises(BackendUnavailable, match="process of its own"):
        backend.observe_steps(lambda rig: None)
    backend.open()
    pid = backend._process.pid
    try:
        assert not _gone(pid) and backend.run_metadata() == {"sim_process": "separate"}
        assert backend.truth()["road_height_m"] == 0.0  # the equilibrium, before any step
        backend.start_clock()
        backend.advance_to(0.0)
        time.sleep(0.3)  # a loop the machine stalls: the plant waits for it, 20 ms ahead at most
        backend._process.receive()
        assert backend._process.step_s <= 0.020 + 1e-9
        blocks, roads, tick = [], [], 0
        fixture_at = None

        def step():
            nonlocal tick, fixture_at
            tick += 1
            backend.advance_to(tick * 1e-3)
            backend.network.poll()
            blocks.append(backend.daq.read())
            roads.append((backend.now_s(), backend.truth()["road_height_m"]))
            if fixture_at is None and tick == 50:
                fixture_at = tick * 1e-3
                backend.fixture("road", kind="sine", amplitude_m=0.01, frequency_hz=5.0)
            return fixture_at is not None and abs(backend.truth()["road_height_m"]) > 1e-4

        assert _until(step), "the road fixture never reached the plant"
        # the road's truth is flat up to the fixture and moves only at a tick after it was sent
        assert all(height == 0.0 for t, height in roads if t <= fixture_at)
        first_moved_s = next(t for t, height in roads if height != 0.0)
        assert first_moved_s > fixture_at
        assert backend.strut_travel.status is not None  # the ECU's frames came through
        samples = [b for b in blocks if b.n_samples]
        # the blocks are the child's SimulatedDaq's: contiguous, timed (first + 1) / rate
        for a, b in zip(samples, samples[1:]):
            assert b.first_sample_index == a.first_sample_index + a.n_samples
        rate = backend.config.daq.sample_rate_hz
        for b in samples:
            assert b.first_sample_time_s == pytest.approx((b.first_sample_index + 1) / rate, abs=1e-12)
            assert np.all(np.isfinite(b.volts)) and b.volts.shape[0] == 3
        assert backend.daq.gap_count == 0
    finally:
        backend.close()
    assert _until(lambda: _gone(pid), 30.0)


def test_an_error_in_the_child_reaches_the_loop_as_the_in_process_rig_raises_it():
    cfg = _config()
    backend = SimBackend(cfg)
    kwargs = backend._rig_kwargs()
    kwargs["daq_channel_names"] = ("body", "chassis", "road")
    with pytest.raises(ValueError, match=r"no accelerometer for channel\(s\) \['chassis'\]"):
        RigProcess(RigProcessSettings(rig_kwargs=kwargs), kwargs["daq_channel_names"], 5000.0)
    backend.open()
    pid = backend._process.pid
    try:
        backend.start_clock()
        backend.fixture("road", kind="sine", amplitude_m=0.01, frequency_hz=5.0)  # the rig has no road
        ticks = iter(range(1, 10**9))
        with pytest.raises(ValueError, match="road profiles need a vehicle model"):
            _until(lambda: backend.advance_to(next(ticks) * 1e-3) is None)
    finally:
        backend.close()
    assert _until(lambda: _gone(pid), 30.0)


@pytest.mark.slow
def test_a_short_realtime_drop_runs_with_the_split_and_analyses(tmp_path, capsys):
    config = load_config(overrides={**LOADED, "sim": {"realtime": True},
                                    "tests": {"drop": {"settle_s": 0.3, "lock_s": 0.1, "lift_s": 0.3,
                                                       "record_s": 0.6}}})
    out = tmp_path / "split.mcap"
    report = run_experiment(config, "drop", "fixed", out)
    assert report.outcome.stopped_by is None
    with RunLog.open(out) as log:
        assert log.metadata["sim_process"] == "separate" and log.metadata["clock"] == "wall"
        accel = log.accel()
        ticks = log.topic_table("/loop/timing", ["tick"])
    assert ticks["tick"][0] == 0 and accel.gaps == 0
    assert -0.002 < accel.time_s[0] < 0.002
    capsys.readouterr()
    assert main(["analyze", str(out), "--format", "csv"]) == 0
    rows = capsys.readouterr().out
    assert "drop" in rows and "fixed" in rows


@pytest.mark.slow
def test_the_child_ends_when_the_run_s_process_is_killed(tmp_path):
    script = textwrap.dedent("""
        import sys, time
        from rig.config import load_config
        from rig.run.backend_sim import SimBackend
        backend = SimBackend(load_config(overrides={"sim": {"realtime": True}}))
        backend.open()
        backend.start_clock()
        print(backend._process.pid, flush=True)
        while True:
            time.sleep(1)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        line = proc.stdout.readline()
        assert line.strip().isdigit(), "the parent did not start its rig process"
        child = int(line)
        assert not _gone(child)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        assert _until(lambda: _gone(child), 30.0), "the rig process outlived its parent"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def _truth_key(truth):
    return tuple(truth[name] for name in sorted(truth))


def test_the_truth_at_a_tick_is_the_plant_at_that_tick_not_a_step_the_child_took_ahead():
    """/sim/truth at tick t is the plant at a time not after t (the same as in-process), also
    when a stalled loop let the child step ahead of it (up to max_ahead_s)."""
    road = {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 5.0}
    n_ticks = 300  # 0.3 s: the simulated drives' heartbeat timeout (0.35 s) never comes
    inline = SimBackend(load_config(overrides={**LOADED, "sim": {"model": "two_dof"}}))  # virtual clock
    inline.open()
    try:
        # the plant at each tick, and the rig as built (the child applies the road at its first step)
        reference = {_truth_key(inline.truth()): 0}
        inline.fixture("road", **road)
        inline.start_clock()
        for k in range(n_ticks + 30):
            inline.advance_to(k * 1e-3)
            reference.setdefault(_truth_key(inline.truth()), k)
    finally:
        inline.close()
    backend = SimBackend(_config(model="two_dof"))
    backend.open()
    try:
        backend.fixture("road", **road)  # applied at time 0, as inline
        backend.start_clock()
        process = backend._process
        at_tick = stalls_ahead = 0
        for k in range(n_ticks):
            backend.advance_to(k * 1e-3)
            if k % 50 == 25:
                # a loop the machine stalls: the child steps ahead of its latest tick meanwhile
                def ahead():
                    process.receive()
                    return process.step_s > backend.now_s() + 0.0015
                assert _until(ahead, 30.0), "the child never stepped ahead of a stalled loop"
                stalls_ahead += 1
            step = reference.get(_truth_key(backend.truth()))
            assert step is not None, f"tick {k}: the truth is no state of the plant"
            assert step <= k, f"tick {k}: the truth is the plant at {step} ms, after the tick"
            at_tick += step == k
        assert stalls_ahead == 6 and at_tick >= stalls_ahead  # a child ahead has the tick's step
    finally:
        backend.close()


def test_a_tick_reads_the_child_s_steps_up_to_the_one_its_schedule_has_reached():
    """RigProcess.receive(t): one packet per step, up to the step the child's schedule has
    reached (the tick's own before the start or when on time; every one waiting for a late
    loop), one read when the child is not there yet. A child-less RigProcess on a socket pair
    here, the test playing the child, so the steps' order does not depend on the machine."""
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    process = RigProcess.__new__(RigProcess)  # its attributes as __init__ sets them, no child
    process.truth, process._truth_names, process._n_channels, process._step_s = None, (), 1, 0.0
    process._truths, process._quit_sent, process._proc, process._sock = deque(maxlen=8), True, None, ours
    process._schedule = None  # not started: up to the tick's own step
    process.bus = SocketBus(ours, "parent", on_packet=process._on_packet, batch=True, owner_polls=True)
    process.daq = ForwardedDaq(["body"], 5000.0, 0.0)
    process.daq.start()
    frame = can.Message(arbitration_id=0x181, is_extended_id=False, data=b"\x01")
    try:
        process.receive(0.001)  # nothing sent yet
        assert process.step_s == 0.0
        for k in (1, 2, 3):
            volts = np.full((1, 5), float(k)).tobytes()
            theirs.send(pack_packet(b"T", [frame], STEP_HEADER.pack(k * 1e-3, 5 * (k - 1), 5, 0) + volts))
        process.receive(0.002)
        assert process.step_s == pytest.approx(0.002)  # steps 1 and 2, step 3 still waiting
        assert len(list(drain(process.bus, "pc"))) == 2
        block = process.daq.read()
        assert (block.first_sample_index, block.n_samples) == (0, 10)
        assert block.volts.tolist() == [[1.0] * 5 + [2.0] * 5]  # copied out of the receive buffer
        process.receive(0.003)
        assert process.step_s == pytest.approx(0.003) and len(list(drain(process.bus, "pc"))) == 1
        assert process.daq.read().volts.tolist() == [[3.0] * 5]
        # a loop late by 10 ms: the child's schedule has reached step 10, every step waiting is read
        process._schedule = (time.monotonic() - 0.010, 1e-3, 0.0004, 0.02)
        for k in (4, 5, 6):
            volts = np.full((1, 5), float(k)).tobytes()
            theirs.send(pack_packet(b"T", [frame], STEP_HEADER.pack(k * 1e-3, 5 * (k - 1), 5, 0) + volts))
        process.receive(0.004)
        assert process.step_s == pytest.approx(0.006) and len(list(drain(process.bus, "pc"))) == 3
        theirs.close()
        with pytest.raises(RigProcessError, match="closed its connection"):
            process.receive(0.007)
    finally:
        process.bus.shutdown()
        ours.close()


def test_a_short_command_timeout_keeps_the_child_closer_to_the_loop():
    assert max_ahead_for([0.05, 5.0]) == 0.02  # the default bound
    assert max_ahead_for([0.01, 0.05]) == pytest.approx(0.004)
    config = load_config(overrides={**LOADED, "sim": {"realtime": True},
                                    "devices": {"road_motor": {"command_timeout_s": 0.01},
                                                "control_strut": {"command_timeout_s": 5.0}}})
    backend = SimBackend(config)
    backend.open()
    try:
        backend.start_clock()
        backend.advance_to(0.0)
        process = backend._process
        assert _until(lambda: (process.receive(), process.step_s >= 0.004 - 1e-9)[1], 60.0)
        time.sleep(0.1)  # a stalled loop: the plant waits 4 ms (0.4 x 10 ms) ahead, no more
        process.receive()
        assert process.step_s <= 0.004 + 1e-9
    finally:
        backend.close()


def test_a_can_error_in_the_child_comes_back_as_its_one_line_cause():
    backend = SimBackend(_config())
    backend.open()
    pid = backend._process.pid
    try:
        backend._process._sock.send(b"K")  # a packet without its header: the child cannot unpack it
        with pytest.raises(RigProcessError, match=r"CanOperationError: a socket-bus packet of 1 bytes has no header"):
            _until(lambda: backend._process.receive() and False, 30.0)
    finally:
        backend.close()
    assert _until(lambda: _gone(pid), 30.0)


def test_a_failed_start_shuts_its_bus_down():
    kwargs = SimBackend(_config())._rig_kwargs()
    kwargs["daq_channel_names"] = ("body", "chassis", "road")
    with pytest.raises(ValueError) as info:
        RigProcess(RigProcessSettings(rig_kwargs=kwargs), kwargs["daq_channel_names"], 5000.0)
    tb = info.tb
    while tb is not None and tb.tb_frame.f_code.co_name != "__init__":
        tb = tb.tb_next
    failed = tb.tb_frame.f_locals["self"]
    assert failed.bus._is_shutdown and failed._sock.fileno() == -1


def test_a_child_catching_up_takes_each_frame_in_at_its_own_tick():
    """A child the machine descheduled catches up tick by tick: each of the loop's frames
    reaches the rig's bus at the rig time of the tick that sent it, not all at the first (its
    drives would see the master's heartbeats 0.4 s old, and report them lost)."""
    settings = RigProcessSettings(rig_kwargs=SimBackend(load_config())._rig_kwargs())
    parent_sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    parent = SocketBus(parent_sock, "parent", batch=True)
    child = _Child(child_sock)
    try:
        parent.send_packet(b"C", payload=settings.to_json())
        child.build()
        ticks_s = [0.0, 0.1, 0.2, 0.3, 0.4]  # the loop's ticks that sent a frame (its heartbeat, say)
        for t in ticks_s:
            parent.send(can.Message(timestamp=t, arbitration_id=0x7E5, is_extended_id=False, data=b"\x05"))
        parent.flush_tx_buffer()
        assert child.link.poll(5.0) == 1
        taken_at_s = []
        relay_send = child.relay.send
        child.relay.send = lambda msg, timeout=None: (taken_at_s.append(child.rig.now_s()), relay_send(msg))
        child._advance(0, 450, 1e-3)
        assert child.rig.now_s() == pytest.approx(0.45)
        assert taken_at_s == pytest.approx(ticks_s)  # each before the step after its tick
    finally:
        child.rig.close()
        child.relay.shutdown()
        parent.shutdown()
        parent_sock.close()
        child_sock.close()


def test_frames_sent_before_the_quit_reach_the_rig_s_bus():
    """The final frames (a final stop's) cross before the child quits mid-run."""
    settings = RigProcessSettings(rig_kwargs=SimBackend(load_config())._rig_kwargs())
    parent_sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    parent = SocketBus(parent_sock, "parent", batch=True)
    child = _Child(child_sock)
    peer = None
    try:
        parent.send_packet(b"C", payload=settings.to_json())
        child.build()
        parent.send_packet(b"S", payload=_START.pack(time.monotonic() + 1000.0, 1e-3))  # no step comes
        child.set_up()
        peer = open_bus(LOCAL_INTERFACE, child.relay.channel_id, None)
        final = can.Message(arbitration_id=0x7E5, is_extended_id=False, data=b"\x01\x02")
        parent.send(final)
        parent.flush_tx_buffer()
        parent.send_packet(b"Q")
        child.run()
        got = list(drain(peer, "peer"))
        assert [bytes(m.data) for m in got if m.arbitration_id == 0x7E5] == [b"\x01\x02"]
    finally:
        if peer is not None:
            peer.shutdown()
        child.rig.close()
        child.relay.shutdown()
        parent.shutdown()
        parent_sock.close()
        child_sock.close()


def test_the_realtime_bench_reports_a_failed_start_not_a_stop(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise RigProcessError("cannot start the simulated rig's process: refused by the test")

    monkeypatch.setattr(rig.run.backend_sim, "RigProcess", refuse)
    with pytest.raises(RigProcessError, match="refused by the test"):
        _paced_run(_Context(True, tmp_path, lambda line: None), 0.1, "separate", "refused")


@pytest.mark.slow
def test_the_realtime_bench_counts_the_loop_thread_s_cpu_and_context_switches(tmp_path):
    run = _paced_run(_Context(True, tmp_path, lambda line: None), 0.5, "separate", "counted")
    assert run["sim_process"] == "separate" and run["summary"]["ticks"] >= 2000  # the shortest sine test
    assert np.isfinite(run["loop_cpu_p50_us"]) and run["loop_cpu_p50_us"] > 0
    voluntary, involuntary = run["loop_voluntary_switches_per_tick"], run["loop_involuntary_switches_per_tick"]
    assert np.isfinite(voluntary) and np.isfinite(involuntary)
    assert voluntary >= 0 and involuntary >= 0 and voluntary + involuntary > 0  # the log's close waits at least
