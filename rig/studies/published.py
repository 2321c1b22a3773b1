"""Published results the simulated rig is compared with (the dissertation's tables)."""

#: Table 4-1: rms gains measured on the real rig, keyed (test, signal, case); test is
#: ``"sine"`` (the sinusoidal test) or ``"drop"``, signal ``"CBA"`` or ``"TDA"``.
TABLE_4_1 = {
    ("drop", "CBA", "fixed"): 0.6206,
    ("drop", "CBA", "passive"): 0.5864,
    ("drop", "TDA", "fixed"): 0.9759,
    ("drop", "TDA", "passive"): 0.9685,
    ("sine", "CBA", "fixed"): 0.6181,
    ("sine", "CBA", "passive"): 0.5240,
    ("sine", "TDA", "fixed"): 1.3152,
    ("sine", "TDA", "passive"): 1.0460,
}

#: Table 5-3: variance gains of the full-scale simulation, 40 mph over a 10 cm bump (section
#: 5.2.4), keyed (response, column). Columns: constant-stiffness passive, constant-stiffness
#: active (hydraulic skyhook), variable-stiffness passive (linear energy sink), variable-stiffness
#: NES (hydraulic actuator on the control mass). The text adds: the NES actuator force is about
#: 60 % of the skyhook's; the control mass moves about 7 cm at most.
TABLE_5_3 = {
    ("body_accel", "constant-passive"): 109.0389,
    ("body_accel", "constant-active"): 64.2818,
    ("body_accel", "variable-passive"): 65.6127,
    ("body_accel", "variable-nes"): 42.9737,
    ("suspension_deflection", "constant-passive"): 80.8817,
    ("suspension_deflection", "constant-active"): 80.8725,
    ("suspension_deflection", "variable-passive"): 84.3834,
    ("suspension_deflection", "variable-nes"): 82.6723,
    ("tire_deflection", "constant-passive"): 1.0562,
    ("tire_deflection", "constant-active"): 1.0100,
    ("tire_deflection", "variable-passive"): 1.0188,
    ("tire_deflection", "variable-nes"): 1.0152,
}

#: Table 5-5: variance gains of the semi-active (MR damper) full-scale simulation, 40 mph over a
#: 10 cm bump (section 5.3.4), keyed (response, column): constant stiffness (vertical MR damper
#: tracking skyhook, control mass locked) and variable stiffness (horizontal MR damper tracking
#: the NES force, vertical tracking skyhook). The text adds: control mass travel under 15 cm;
#: the horizontal damper's current is bang-bang.
TABLE_5_5 = {
    ("body_accel", "constant"): 50.7306,
    ("body_accel", "variable"): 35.5151,
    ("suspension_deflection", "constant"): 99.9988,
    ("suspension_deflection", "variable"): 112.1389,
    ("tire_deflection", "constant"): 1.0669,
    ("tire_deflection", "variable"): 1.0450,
}
