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
