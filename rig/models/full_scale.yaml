# Config layer of the full-scale vehicle model (sim.model: full_scale), merged between the
# embedded default (rig/default_config.yaml) and the user's file. The three-DOF variable-
# stiffness quarter car at full scale (Table 2-1 masses and rates, sim_backend/vehicle_params.yaml)
# on a road profile (tests bump, hump, road_sine, random_road); no road motor. Reference: docs/config.md.

daq:
  channels:                   # accelerometer ranges for a car on a road at 40 mph
    - name: body
      physical_channel: Dev1/ai0
      sensitivity_v_per_g: 0.1    # +-50 g at +-5 V
      bias_v: 0.0
    - name: wheel
      physical_channel: Dev1/ai1
      sensitivity_v_per_g: 0.02   # +-250 g
      bias_v: 0.0
    - name: road
      physical_channel: Dev1/ai2
      sensitivity_v_per_g: 0.005  # +-1000 g (a 10 cm, 1 m bump at 40 mph reaches ~65 g)
      bias_v: 0.0

sim:
  sensors:
    body:  {noise_g_rms: 0.002, bias_v: 0.0}
    wheel: {noise_g_rms: 0.01, bias_v: 0.0}
    road:  {noise_g_rms: 0.05, bias_v: 0.0}

safety:
  limits:
    body_accel_g:       {soft: 3.0, hard: 10.0, debounce_samples: 5}
    wheel_accel_g:      {soft: 100.0, hard: 200.0, debounce_samples: 5}
    road_accel_g:       {soft: 500.0, hard: 900.0, debounce_samples: 5}
    strut_position_m:   {soft: [0.30, 0.61], hard: [0.25, 0.64], debounce_samples: 3}
    strut_velocity_mps: {soft: 2.0, hard: 2.9, debounce_samples: 3}
    strut_force_n:      {soft: 8000.0, hard: 15000.0, debounce_samples: 3}
    strut_tracking_error_m: {soft: 0.002, hard: 0.01, debounce_samples: 5}
    suspension_travel_m: {soft: [-0.12, 0.12], hard: [-0.15, 0.15], debounce_samples: 3}   # bump stops at +-0.10 m
    vertical_force_n:   {soft: 8000.0, hard: 15000.0, debounce_samples: 3}
    body_travel_m:      {soft: null, hard: null}     # the car rides over the road: its travel is the suspension travel above
  plausibility:
    strut_lock_s: 1.0   # the control mass moves to its lock position at about 0.1 m/s (5.5 cm: 0.62 s) before it locks
