# Parameters of the simulated full-scale vehicle plants (sim_backend/vehicle.py,
# sim_backend/actuators.py), SI units unless a note says otherwise.
#
# Every entry: value, unit, provenance and a note.
#   given      quoted from the dissertation (docs/references.md; line numbers of its plain-text
#              extraction) or a physical constant
#   estimated  chosen with the reasoning in `note` (the text does not give it)
#   numerical  a property of the simulation, not of the car
# Numbers are written with a decimal point and an explicit exponent sign (1.0e+5): YAML 1.1 reads
# "1e5" as a string. The loader converts everything with float() anyway.
# The free lengths of the vertical and horizontal struts are NOT here: they are derived
# (vehicle.VehicleParams.derived) so that the unexcited passive equilibrium of the three-DOF car
# (no force elements, control mass released, flat road) is the design geometry: wishbone
# horizontal (theta = 0) and the control mass at design_control_position_m.

# ---------------------------------------------------------------- quarter car (Table 2-1 / 5-1)
body_mass_kg:
  value: 315.0
  unit: kg
  provenance: given
  note: ms, Table 2-1 (line 2109) and Table 5-1 (line 4649), "Renault Megane Coupe".
wheel_mass_kg:
  value: 37.5
  unit: kg
  provenance: given
  note: mu, Table 2-1 (line 2109) and Table 5-1 (line 4649).
strut_stiffness_n_per_m:
  value: 29500.0
  unit: N/m
  provenance: given
  note: >-
    ks, Table 2-1 / 5-1: the suspension spring of the two-DOF car (its nominal stiffness) and the
    vertical strut's spring of the three-DOF car (section 4.2.5, line 4059: "the vertical strut
    and tire damping and stiffness used are the ones given in Table 2-1").
strut_damping_n_s_per_m:
  value: 1500.0
  unit: N s/m
  provenance: given
  note: bs, Table 2-1 / 5-1 (printed "N/m/s"); nominal damping of the two-DOF car, along the strut in the three-DOF car.
tire_stiffness_n_per_m:
  value: 210000.0
  unit: N/m
  provenance: given
  note: kt, Table 2-1 / 5-1. The tire is linear (bilateral, it can pull) as chapter 5 assumes (lines 4325, 4787).
tire_damping_n_s_per_m:
  value: 0.0
  unit: N s/m
  provenance: given
  note: >-
    bt. Table 2-1 lists none and the two-DOF model (2-2) has no tire damper; (4-2) has a bt
    term, kept in the equations, zero here.
gravity_m_per_s2:
  value: 9.81
  unit: m/s^2
  provenance: given
  note: standard gravity (the value of the rig's parameter file).

# ---------------------------------------------------------------- two-DOF modulated elements
modulated_damping_min_n_s_per_m:
  value: 900.0
  unit: N s/m
  provenance: given
  note: Lower end of the modulated damping coefficient, section 2.5 (line 2117); set_modulation clamps to it.
modulated_damping_max_n_s_per_m:
  value: 1670.0
  unit: N s/m
  provenance: given
  note: Upper end of the modulated damping coefficient, section 2.5.
modulated_stiffness_min_n_per_m:
  value: 17000.0
  unit: N/m
  provenance: given
  note: Lower end of the modulated stiffness, section 2.5.
modulated_stiffness_max_n_per_m:
  value: 30600.0
  unit: N/m
  provenance: given
  note: Upper end of the modulated stiffness, section 2.5.

# ---------------------------------------------------------------- three-DOF geometry (section 4.1.3)
control_mass_kg:
  value: 11.8
  unit: kg
  provenance: estimated
  note: >-
    md, the strut top mount B on its horizontal carriage with the moving halves of the horizontal
    strut and force element. Not given at full scale: the rig's md/ms = 1.5/40 applied to 315 kg
    (11.8 kg). A lighter md raises the stiffest mode (the horizontal MR damper at 2 A on md:
    2620 rad/s here).
arm_inertia_kg_m2:
  value: 0.215
  unit: kg m^2
  provenance: estimated
  note: Ic, lower wishbone about its body pivot O without the wheel's point mass; a 4 kg steel arm of 0.40 m (m l^2 / 3).
arm_wheel_length_m:
  value: 0.402
  unit: m
  provenance: estimated
  note: >-
    lD, pivot O to wheel centre. Not given at full scale. The rig's proportions (lD 0.30, lA 0.24,
    H 0.30, d0 0.34 m in rig_params.yaml) scaled by 0.4556 / 0.34 = 1.34, so that the rig's design
    point is the text's passive equilibrium d = 45.56 cm (line 4075). (Ten times the rig's
    lengths would put a 3 m wishbone under a car and could not have d0 = 45.56 cm.)
arm_strut_length_m:
  value: 0.3216
  unit: m
  provenance: estimated
  note: lA, pivot O to the lower strut eye A (the rig's 0.24 m x 1.34; motion ratio lA/lD 0.8).
strut_mount_height_m:
  value: 0.402
  unit: m
  provenance: estimated
  note: H, height of the top mount B above O (the rig's 0.30 m x 1.34).
design_control_position_m:
  value: 0.4556
  unit: m
  provenance: given
  note: >-
    d0, the equilibrium position of the control mass in the passive case, line 4075 ("The value
    d = 45.56cm is the equilibrium position of the control mass"): B 13.4 cm outboard of A, the
    strut leaning 18.4 deg. The free lengths are derived to make it the passive equilibrium.
wheel_bump_travel_m:
  value: 0.10
  unit: m
  provenance: estimated
  note: >-
    Jounce: the wheel rises this far relative to the body (lD sin(theta), from the design
    geometry theta = 0) before the bump stop between wishbone and body engages; a car's usual
    8-10 cm. Not in (4-2), which assumes the linear range (assumption 3): the stops act only
    outside the travel. They are needed: released, the control mass lets the wheel rise along
    an almost constant strut length (d moving out), and a large input (the 25 cm hump at 40 mph)
    otherwise folds the wishbone past vertical (a second rest state at theta = 101 deg).
wheel_rebound_travel_m:
  value: 0.10
  unit: m
  provenance: estimated
  note: "Rebound: the wheel drops this far relative to the body before the rebound stop engages."
wheel_stop_stiffness_n_per_m:
  value: 500000.0
  unit: N/m
  provenance: estimated
  note: Rubber bump and rebound stops at the wheel, linear (0 removes them).
horizontal_strut_stiffness_n_per_m:
  value: 29500.0
  unit: N/m
  provenance: estimated
  note: >-
    ku (4-66). Not given. The same spring as the vertical strut (the rig uses two identical
    struts). The compressed leaning strut gives d a net stiffness of -6.0 kN/m at d0 (its spring
    +2.95, its 4.2 kN compression -8.97); the released car is statically stable for ku above
    about 12.6 kN/m (the plant refuses less). With 29.5 kN/m the released control mass softens
    the wheel rate from 13.7 kN/m (locked at d0; 17.1 at 40 cm, 6.6 at 50 cm) to 9.9 kN/m.
horizontal_strut_damping_n_s_per_m:
  value: 1500.0
  unit: N s/m
  provenance: estimated
  note: bu (4-66). Not given; the same damper as the vertical strut.

# ---------------------------------------------------------------- hydraulic actuator (Table 5-2)
hydraulic_alpha_n_per_m5:
  value: 4.515e+13
  unit: N/m^5
  provenance: given
  note: alpha of (5-4), Table 5-2 (line 4669).
hydraulic_beta_1_per_s:
  value: 1.0
  unit: 1/s
  provenance: given
  note: beta of (5-4), Table 5-2.
hydraulic_gamma_n_per_m2_5_kg0_5:
  value: 1.545e+9
  unit: N/(m^2.5 kg^0.5)
  provenance: given
  note: gamma of (5-4), Table 5-2 (printed N/m^(5/2) kg^(1/2)).
valve_time_constant_s:
  value: 0.03333333333333333
  unit: s
  provenance: given
  note: tau of (5-5), Table 5-2 (1/30 s).
supply_pressure_pa:
  value: 10342500.0
  unit: Pa
  provenance: given
  note: Ps, Table 5-2 (1500 psi). Maximum actuator force A Ps = 3465 N.
piston_area_m2:
  value: 3.35e-4
  unit: m^2
  provenance: given
  note: A, the actuator's pressure area, Table 5-2.
valve_gain_m_per_a:
  value: 1.0e-3
  unit: m/A
  provenance: estimated
  note: >-
    K of (5-5), the valve's DC gain (spool travel per ampere). An assumption: Table 5-2 does not
    give it. With 1 mm/A the blocked actuator reaches half the supply pressure at 1.5 mA, and a
    piston moving at 0.5 m/s needs about 1.5 A of current to keep its pressure.

relief_pressure_pa:
  value: 10342500.0
  unit: Pa
  provenance: estimated
  note: >-
    Cross-port relief valves limit |PL| to this pressure (an addition to 5-4, which alone lets a
    closed valve's oil column, alpha A^2 = 5.1e6 N/m, build any pressure under an external load).
    Set at Ps: the actuator force is at most A Ps = 3465 N.

# ---------------------------------------------------------------- MR damper (Table 5-4)
mr_a0:
  value: 164.8
  unit: force unit
  provenance: given
  note: A0 of P2(i) (5-39), Table 5-4 (line 4973). Force unit = mr_force_unit_n.
mr_a1:
  value: 1316.5
  unit: force unit / A
  provenance: given
  note: A1 of (5-39), Table 5-4.
mr_a2:
  value: 1407.8
  unit: force unit / A^2
  provenance: given
  note: A2 of (5-39), Table 5-4.
mr_a3:
  value: -1562.8
  unit: force unit / A^3
  provenance: given
  note: A3 of (5-39), Table 5-4.
mr_a4:
  value: 388.8
  unit: force unit / A^4
  provenance: given
  note: A4 of (5-39), Table 5-4. P2 rises monotonically from 164.8 at 0 A to 2147.4 at 2 A.
mr_b0:
  value: 5.8646
  unit: '1'
  provenance: given
  note: b0 of Sb(v) (5-40), Table 5-4.
mr_b1:
  value: 0.0060
  unit: 1 / velocity unit
  provenance: given
  note: b1 of (5-40), Table 5-4. Velocity unit = mr_velocity_unit_m_per_s.
mr_b2:
  value: 0.2536
  unit: 1 / velocity unit
  provenance: given
  note: b2 of (5-40), Table 5-4.
mr_v0:
  value: 0.6248
  unit: velocity unit
  provenance: given
  note: >-
    v0 of (5-41), Table 5-4: Sb changes sign at v = v0 (1.59 cm/s), so the damper pushes with
    -0.273 P2(i) at rest. Override 0.0 for a damper centred on zero velocity.
mr_h0:
  value: 299.7733
  unit: 1/s
  provenance: given
  note: h0 of P1(i) (5-43), Table 5-4.
mr_h1:
  value: -210.32
  unit: 1/(s A)
  provenance: given
  note: h1 of (5-43), Table 5-4. P1 has its minimum 280 1/s at 0.19 A (condition 5-44 holds).
mr_h2:
  value: 566.0
  unit: 1/(s A^2)
  provenance: given
  note: h2 of (5-43), Table 5-4. P1(2 A) = 2087 1/s.
mr_force_bias:
  value: 0.0
  unit: force unit
  provenance: given
  note: Fbias of (5-45), Table 5-4.
mr_max_current_a:
  value: 2.0
  unit: A
  provenance: estimated
  note: >-
    imax of (5-52, 5-53): not given as a number; 2 A is the usual coil limit of automotive MR
    dampers and where P2 (Table 5-4) is still rising. Damper currents are clamped to [0, imax].
mr_force_unit_n:
  value: 1.0
  unit: N per force unit
  provenance: estimated
  note: >-
    Table 5-4 states no units. P2 read in newtons: 1715 N at 1 A and 2147 N at 2 A (times Sb of
    about 1.1 at 0.5 m/s), an automotive MR damper's force range (1-3 kN at 1 A, 0.5 m/s).
mr_velocity_unit_m_per_s:
  value: 0.0254
  unit: m/s per velocity unit
  provenance: estimated
  note: >-
    Table 5-4 states no units. The velocity of Sb read in in/s (Song et al., ref. [78], Virginia
    Tech): v0 = 1.59 cm/s, Sb saturates near 10 cm/s and is 1.10 at 0.5 m/s, 1.47 at 1 m/s.
    Read in m/s the damper would push against the motion for every v below 0.62 m/s (Sb(0.5 m/s)
    = -0.056); in cm/s Sb would reach 11.5 at 1 m/s (20 kN at 1 A). In SI: b1 = 0.2362 s/m,
    b2 = 9.984 s/m, v0 = 0.01587 m/s.

# ---------------------------------------------------------------- lock servo and integration
strut_lock_speed_m_per_s:
  value: 0.1
  unit: m/s
  provenance: estimated
  note: >-
    The strut lock moves the control mass to the commanded position at most this fast (0.56 s from
    45.56 to 40 cm), then holds it rigidly.
servo_gain_1_per_s:
  value: 50.0
  unit: 1/s
  provenance: numerical
  note: "Lock servo velocity = clip(gain x error, +-speed): a 20 ms exponential approach at the end of a move."
integration_rate_hz:
  value: 10000.0
  unit: Hz
  provenance: numerical
  note: >-
    Fixed internal step of the semi-implicit Euler integrator. Stiffest local modes: the
    horizontal MR damper at 2 A on the control mass (P1 times the slope of Sb P2 at vr = 0,
    37.9 kN s/m, on md: 2620 rad/s, omega h = 0.26), the horizontal hydraulic actuator's oil
    column alpha A^2 = 5.07e6 N/m on md (655 rad/s, 0.066). The stiff pressure equation is
    integrated implicitly. The loader refuses rates with omega h > 0.5. Checked: a 10 cm, 4 m
    bump at 40 mph gives the same rms body acceleration at 10 and 40 kHz within 3.4e-4 (MR dampers
    at 2 A, hydraulic actuators driven).
