# The complete default configuration of the simulated 1:10 quarter-car rig.
# A user file (rig run ... --config FILE) overrides parts of it: mappings merge key by key,
# everything else (numbers, strings, lists) replaces the default. Units are in the key names.
# Reference: docs/config.md.

backend: sim                  # sim (simulated rig) | hardware (the lab rig)

can:
  interface: virtual          # any python-can interface: virtual, socketcan, pcan, kvaser, ...
  channel: quarter-car-rig    # the sim backend appends a unique suffix per run
  bitrate: 1000000            # bit/s

devices:
  heartbeat_period_s: 0.1     # rig-PC heartbeat frame period
  road_motor:
    node_id: 1
    status_period_s: 0.002
    status_timeout_s: 0.006   # status older than this is stale (three periods)
    command_timeout_s: 0.05   # the drive stops itself when commands are older than this
    max_torque_nm: 3.0        # software limit on the motor shaft torque command
    protocol: canopen         # canopen: the stock CiA 402 drive (the default); rig-dbc: the rig's frame contract (a gateway)
    eds_file: null            # canopen: the drive's EDS (null: drivers/smartmotor_cia402.eds)
    gear_ratio: 49.0          # canopen: motor revolutions per crank revolution
    encoder_counts_per_rev: 4000  # canopen: position counts per motor revolution (to confirm on the motor)
  control_strut:
    node_id: 2
    status_period_s: 0.001
    status_timeout_s: 0.003
    command_timeout_s: 0.05
    reports_current: true          # the strut sends StrutDrive (protocol 2.2); false: no current supervision
    drive_status_period_s: 0.005   # StrutDrive (actuator current) frame period (1:10 rig)
    drive_status_timeout_s: 0.015  # three periods

daq:
  device: Dev1                # NI USB-6251 device name (hardware backend)
  sample_rate_hz: 5000        # per channel
  range_v: 5.0                # input range +-range_v
  terminal_config: differential
  calibration_file: null      # a YAML file of calibration records by channel name (docs/config.md)
  channels:                   # rows of every DAQ block, in this order
    - name: body
      physical_channel: Dev1/ai0
      sensitivity_v_per_g: 0.1    # conditioned accelerometer output, V/g
      bias_v: 0.0                 # output at 0 g, V
      # the calibration record (optional; docs/daq.md, "Calibration records"), e.g.
      # serial: "LW123456"
      # calibrated_on: 2026-03-01  # ISO dates
      # calibration_due: 2027-03-01  # hardware runs warn after it, refuse 30 days after it
    - name: wheel
      physical_channel: Dev1/ai1
      sensitivity_v_per_g: 0.1
      bias_v: 0.0
    - name: road
      physical_channel: Dev1/ai2
      sensitivity_v_per_g: 0.1
      bias_v: 0.0

control:
  rate_hz: 1000               # control loop rate
  realtime_priority: null     # SCHED_FIFO priority 1..99 of a wall-clock loop (needs the rights; null: off)
  lock_memory: false          # mlockall() during a wall-clock loop (needs the rights)

log:
  writer: auto                # where the run log is encoded and written: auto (process on the wall clock, thread on the virtual clock) | thread | process (docs/run-log-format.md)

sim:
  seed: 0
  realtime: false             # pace the simulated rig to the wall clock
  process: auto               # where a paced run's simulated rig runs: auto (separate when realtime) | inline | separate (docs/sim-process.md)
  model: rig                  # rig (the 1:10 rig) | full_scale (3-DOF car, Table 2-1) | two_dof (linear 2-DOF car)
  force_elements: none        # full_scale only: none | hydraulic (both actuators) | hydraulic_vertical | hydraulic_horizontal | mr (sections 5.2, 5.3)
  plant: {}                   # overrides of sim_backend/rig_params.yaml (vehicle models: vehicle_params.yaml) by name (SI)
  sensors:                    # the simulated accelerometers' true imperfections
    body:  {noise_g_rms: 0.002, bias_v: 0.0}
    wheel: {noise_g_rms: 0.002, bias_v: 0.0}
    road:  {noise_g_rms: 0.002, bias_v: 0.0}

controllers: {}               # parameters of control laws by case name, e.g. skyhook: {skyhook_damping_n_s_per_m: 2500}
                              # (rig controllers lists every law's parameters, units and defaults)

tests:
  sine:
    torque_nm: 1.0            # constant motor shaft torque during the excitation (on the drive's back-EMF limit: crank ~1.6 Hz, same above ~0.3 N m)
    settle_s: 2.0             # motor off, strut released: the rig settles (fixed case: lock position found here)
    lock_s: 0.5               # strut moves to and locks at its position (fixed case)
    runup_s: 4.0              # torque ramps up and the crank speed settles
    duration_s: 12.0          # the excitation analysed (steady state, whole cycles)
    rampdown_s: 1.0           # torque ramps to zero, drive disabled
  drop:
    height_m: 0.02            # lift of the tire above the road before release
    settle_s: 2.0
    lock_s: 0.5
    lift_s: 1.5               # body and wheel lifted (at 0.1 m/s) and held
    record_s: 3.0             # after release
  # the vehicle models' road tests (sim.model full_scale or two_dof; rig/models/*.yaml)
  bump:                       # 40 mph over a bump (sections 4.2.5.1, 5.2.4, 5.3.4)
    height_m: 0.10
    length_m: 4.0             # along the road (not stated in the text; a 1 m bump at 40 mph drives the wheel at ~5.6 m/s)
    speed_mps: 17.8816        # 40 mph
    settle_s: 1.0             # flat road: the car settles (fixed case: lock position found here)
    lock_s: 0.5
    record_s: 3.0             # from the bump's start: what is analysed
  hump:                       # 40 mph over a Gaussian speed hump (section 2.5.1)
    height_m: 0.25
    spread_m: 3.5
    speed_mps: 17.8816
    settle_s: 1.0
    lock_s: 0.5
    record_s: 3.0
  road_sine:                  # one point of a frequency sweep (rig sweep): r = A sin(2 pi f t)
    amplitude_m: 0.01
    frequency_hz: 1.0
    settle_cycles: 10         # cycles before the record (transient dies out)
    cycles: 10                # whole cycles analysed (variance gain, equation 4-84)
    settle_s: 0.5
    lock_s: 0.0
  random_road:                # an ISO 8608 random road (docs/vehicle-models.md), seeded by sim.seed
    road_class: C             # A..H: Gd(0.1 cycles/m) = 16e-6 * 4^k m^3 (C: 256e-6)
    speed_mps: 17.8816        # 40 mph
    length_m: 200.0           # the stretch analysed, after the fade-in, m
    min_frequency_cycles_per_m: 0.011   # ISO 8608's band: 0.011 .. 2.83 cycles/m (90 m .. 0.35 m)
    max_frequency_cycles_per_m: 2.83    # x speed_mps must stay <= 200 Hz
    fade_s: 2.0               # raised-cosine fade-in from the flat road; its response is not analysed
    settle_s: 1.0
    lock_s: 0.5

safety:                       # the safety supervisor (docs/safety.md): limits, checks, actions
  # actions, least severe first: indicate (log only) < hold (keep the last safe command while the
  # condition lasts) < controlled_stop (motor torque ramps to zero over stop_ramp_s, strut locked
  # where it is, run ends) < power_off (drives disabled at once, PC heartbeat says fault, run ends)
  startup_grace_s: 0.05       # device freshness is enforced after this (first statuses in flight)
  stop_ramp_s: 0.02           # controlled stop: motor torque ramp to zero, s
  stop_confirm_s: 0.2         # after a stop, keep commanding the safe state until both devices
                              # report it (crank at rest), at most this long
  latch_faults: true          # a run stopped by the supervisor latches; next run needs --reset-faults
  latch_dir: null             # where the latch lives; null: with the rig (hardware: the user's state
                              # folder ~/.local/state/quarter-car-rig; sim: the run log's folder)
  limits:                     # soft/hard: |value| above a number, or outside a [min, max] range
    body_accel_g:       {soft: 2.0, hard: 5.0, debounce_samples: 5}      # DAQ samples (5 = 1 ms)
    wheel_accel_g:      {soft: 5.0, hard: 15.0, debounce_samples: 5}
    road_accel_g:       {soft: 10.0, hard: 20.0, debounce_samples: 5}
    crank_speed_rad_s:  {soft: 12.0, hard: 15.0, debounce_samples: 3}    # control ticks
    motor_current_a:    {soft: 12.0, hard: 20.0, debounce_samples: 5}
    motor_torque_nm:    {soft: 3.0, debounce_samples: 1}                 # requested, before the clamp
    strut_position_m:   {soft: [0.25, 0.43], hard: [0.20, 0.48], debounce_samples: 3}
    strut_velocity_mps: {soft: 1.0, hard: 2.0, debounce_samples: 3}
    strut_force_n:      {soft: 1000.0, hard: 2000.0, debounce_samples: 3}
    strut_tracking_error_m: {soft: 0.0005, hard: 0.001, debounce_samples: 5}  # locked strut vs its lock command
    strut_current_a:    {soft: 8.0, hard: 12.0, debounce_samples: 10}   # control ticks (2 StrutDrive frames); fault-free: sine 1.3 A, drop 2.2 A (fixed)
    body_travel_m:      {soft: 0.08, hard: 0.12, debounce_samples: 5}    # estimated from the body accelerometer (docs/safety.md); fault-free: sine 1.3 cm, drop 5 cm
    loop_lateness_s:    {soft: 0.01, hard: 0.025, debounce_samples: 1}
    can_bad_frames:     {soft: 5, hard: 100, debounce_samples: 1}        # unknown + malformed frames per window
  sensors:                    # per accelerometer channel
    nan_action: controlled_stop
    stuck_samples: 250        # identical consecutive samples (50 ms at 5 kHz); 0 disables
    stuck_action: controlled_stop
    saturation_margin_v: 0.05 # a sample within this of +-daq.range_v is saturated
    saturation_samples: 3     # consecutive saturated samples that trip
    saturation_action: controlled_stop
    disconnected_floor_g: 0.003        # a channel whose rms about its 0 V reading stays below this ...
    disconnected_window_s: 0.2         # ... over this window (1000 samples) ...
    disconnected_min_crank_speed_rad_s: 4.0  # ... while the crank turns at least this fast is disconnected
    disconnected_action: controlled_stop     # (fault-free at 4 rad/s: road ~0.03 g rms; 0 V + 1 LSB: 0.0012 g)
  daq:
    gap_action: controlled_stop
    overrun_action: controlled_stop
  loop:
    max_consecutive_overruns: 60   # a loop catching up after a stall under the 25 ms lateness limit stays below this
    overrun_action: controlled_stop
  devices:                    # freshness timeouts: devices.<device>.status_timeout_s
    stale_action: controlled_stop
    fault_action: controlled_stop
  can:
    bad_frames_window_s: 0.1
  plausibility:               # command versus response (docs/safety.md, "Plausibility")
    motor_torque_constant_nm_per_a: 0.15   # SM3440D: motor current per N m of shaft torque is 1/this
    motor_current_tolerance_a: 1.0  # current more than this beyond the command's (torque / constant) ...
    motor_min_torque_nm: 0.2        # ... or, for commands at least this large, short of it ...
    motor_min_speed_rad_s: 2.0      # ... while the crank turns slower than this the torque's way (back-EMF limit) ...
    motor_response_s: 0.02          # ... for longer than this: the drive does not follow
    motor_action: controlled_stop
    strut_lock_s: 0.1               # a strut commanded to lock reports locked within this (each new lock position)
    strut_action: controlled_stop
