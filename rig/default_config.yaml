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
  control_strut:
    node_id: 2
    status_period_s: 0.001
    status_timeout_s: 0.003
    command_timeout_s: 0.05

daq:
  device: Dev1                # NI USB-6251 device name (hardware backend)
  sample_rate_hz: 5000        # per channel
  range_v: 5.0                # input range +-range_v
  terminal_config: differential
  channels:                   # rows of every DAQ block, in this order
    - name: body
      physical_channel: Dev1/ai0
      sensitivity_v_per_g: 0.1    # conditioned accelerometer output, V/g
      bias_v: 0.0                 # output at 0 g, V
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

sim:
  seed: 0
  realtime: false             # pace the simulated rig to the wall clock
  plant: {}                   # overrides of sim_backend/rig_params.yaml by parameter name (SI)
  sensors:                    # the simulated accelerometers' true imperfections
    body:  {noise_g_rms: 0.002, bias_v: 0.0}
    wheel: {noise_g_rms: 0.002, bias_v: 0.0}
    road:  {noise_g_rms: 0.002, bias_v: 0.0}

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
