# Config layer of the linear two-DOF quarter car (sim.model: two_dof, section 2.1, Table 2-1),
# merged between the embedded default and the user's file. A body and a wheel with a modulated
# damper and a modulated spring between them (StrutSetpoint kind "modulation"); no control mass
# and no road motor. Reference: docs/config.md.

daq:
  channels:
    - name: body
      physical_channel: Dev1/ai0
      sensitivity_v_per_g: 0.1
      bias_v: 0.0
    - name: wheel
      physical_channel: Dev1/ai1
      sensitivity_v_per_g: 0.02
      bias_v: 0.0
    - name: road
      physical_channel: Dev1/ai2
      sensitivity_v_per_g: 0.005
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
    strut_position_m:   {soft: null, hard: null}     # no control mass
    strut_velocity_mps: {soft: null, hard: null}
    strut_force_n:      {soft: null, hard: null}
    strut_tracking_error_m: {soft: null, hard: null}
    suspension_travel_m: {soft: [-0.25, 0.25], hard: [-0.30, 0.30], debounce_samples: 3}   # linear car: no bump stops; the hump reaches 0.20 m
    vertical_force_n:   {soft: 8000.0, hard: 15000.0, debounce_samples: 3}
    body_travel_m:      {soft: null, hard: null}     # the car rides over the road: its travel is the suspension travel above
