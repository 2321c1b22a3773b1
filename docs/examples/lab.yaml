# Example config for the lab rig (backend: hardware). Copy, adjust, then:
#   rig daq-check --config lab.yaml           # the accelerometer chain first, rig at rest
#   rig run sine --case fixed --config lab.yaml
# Only what differs from the embedded default is needed (rig config --config lab.yaml shows all).
backend: hardware

can:
  interface: socketcan        # or pcan (channel PCAN_USBBUS1), kvaser (channel 0), ...
  channel: can0
  bitrate: 1000000

daq:
  device: Dev1                # as listed by NI MAX / nilsdev
  sample_rate_hz: 5000
  range_v: 5.0
  terminal_config: differential
  channels:                   # sensitivities from the calibration sheets x conditioner gain
    - {name: body,  physical_channel: Dev1/ai0, sensitivity_v_per_g: 0.1, bias_v: 0.0}
    - {name: wheel, physical_channel: Dev1/ai1, sensitivity_v_per_g: 0.1, bias_v: 0.0}
    - {name: road,  physical_channel: Dev1/ai2, sensitivity_v_per_g: 0.1, bias_v: 0.0}

devices:
  road_motor:
    max_torque_nm: 1.0        # keep the software limit close to the test torque on the real rig

safety:
  latch_dir: null             # null: the latch lives in ~/.local/state/quarter-car-rig on this PC;
                              # name a shared folder if several PCs drive this rig
