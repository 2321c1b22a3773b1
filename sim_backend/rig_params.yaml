# Parameters of the simulated 1:10 quarter-car rig (sim_backend/plant.py), SI units.
#
# Every entry: value, unit, provenance and a note.
#   given      quoted from the dissertation (docs/references.md; line numbers of its plain-text
#              extraction) or a physical constant
#   estimated  chosen from the hardware named in section 4.2.4, with the reasoning in `note`
#   fitted     adjusted by `python -m rig.fit` to Table 4-1, only inside `bounds` (physical limits)
#   numerical  a property of the simulation, not of the rig
# Numbers are written with a decimal point and an explicit exponent sign (1.0e+5): YAML 1.1 reads
# "1e5" as a string. The loader converts everything with float() anyway.
# Free lengths of the two struts are NOT here: they are derived (params.RigParams.derived) so that
# the unexcited passive equilibrium sits at the design geometry below (wishbone horizontal,
# control mass at design_control_position_m) whatever the spring rates are.

# ---------------------------------------------------------------- quarter car
body_mass_kg:
  value: 40.0
  unit: kg
  provenance: estimated
  note: >-
    Sprung mass on the guide rails. Given (line 3965): "80/20 aluminium framing and then loaded
    with a solid steel cylinder weighing approximately 80lbs" = 36.3 kg; plus about 3.7 kg for the
    80/20 frame, four linear ball-bearing carriages and the strut brackets.
wheel_mass_kg:
  value: 4.58862
  unit: kg
  provenance: fitted
  bounds: [2.0, 5.0]
  note: >-
    Wheel, tire, hub with its accelerometer, axle and the outer half of the lower wishbone,
    lumped at the wheel centre: a small pneumatic wheel (about 25 cm) with a steel hub on a 1:10
    rig. Full scale mu/ms = 37.5/315 = 0.12 would give 4.8 kg at 40 kg; bounds 2-5 kg.
control_mass_kg:
  value: 1.5
  unit: kg
  provenance: estimated
  note: >-
    Top mount B of the vertical strut on its horizontal carriage: carriage, fork clamp, upper
    half of the fork and the moving half of the horizontal strut.
arm_inertia_kg_m2:
  value: 0.03
  unit: kg m^2
  provenance: estimated
  note: >-
    Ic, moment of inertia of the lower wishbone about its body pivot O without the wheel's point
    mass: a steel/aluminium arm of about 1 kg and 0.3 m (m l^2 / 3 = 0.03).
arm_wheel_length_m:
  value: 0.30
  unit: m
  provenance: estimated
  note: lD, pivot O to wheel centre; the scooter fork (about 0.35 m long) sets the rig's scale.
arm_strut_length_m:
  value: 0.24
  unit: m
  provenance: estimated
  note: lA, pivot O to the lower strut eye A (motion ratio near 0.75 as on a double wishbone).
strut_mount_height_m:
  value: 0.30
  unit: m
  provenance: estimated
  note: H, height of the top mount B above O; a PCX fork leg is about 0.33 m eye to eye.
design_control_position_m:
  value: 0.34
  unit: m
  provenance: estimated
  note: >-
    d0, horizontal distance of B from O at the unexcited passive equilibrium: B 0.10 m outboard
    of A (strut leaning 18 deg), so the strut force has a horizontal component the horizontal
    strut must carry and the effective stiffness depends on d (section 3.2).
strut_stiffness_n_per_m:
  value: 6146.23
  unit: N/m
  provenance: fitted
  bounds: [3000.0, 20000.0]
  note: >-
    ks of the vertical strut. A 2011 Honda PCX front fork (line 3966) has two legs of roughly
    3-8 N/mm each (not checked against Honda data); the bounds span one soft leg to a stiff
    complete fork. The strut is preloaded (free length derived), so ks sets the body mode, not
    the static sag.
strut_damping_n_s_per_m:
  value: 1497.52
  unit: N s/m
  provenance: fitted
  bounds: [100.0, 1500.0]
  note: bs of the fork's damper (linearised); a scooter fork is lightly damped.
strut_topout_extension_m:
  value: 0.03
  unit: m
  provenance: estimated
  note: >-
    The fork extends this far beyond its static length before it tops out (rebound stop). The
    fork spring is preloaded, so a hanging wheel rests on this stop.
strut_bumpstop_compression_m:
  value: 0.06
  unit: m
  provenance: estimated
  note: Compression from static length to the bump stop (PCX fork travel is about 90 mm).
strut_stop_stiffness_n_per_m:
  value: 200000.0
  unit: N/m
  provenance: estimated
  note: Rubber top-out / bump stop, linear.
horizontal_strut_stiffness_n_per_m:
  value: 4034.54
  unit: N/m
  provenance: fitted
  bounds: [4000.0, 25000.0]
  note: ku (4-66) of the horizontal strut, the second PCX fork (same range as ks).
horizontal_strut_damping_n_s_per_m:
  value: 350.0
  unit: N s/m
  provenance: fitted
  bounds: [50.0, 1500.0]
  note: >-
    bu (4-66) of the horizontal strut's damper. Chosen (second pass, a one-parameter scan on the
    CLI-mirrored experiment of rig/studies/fit.py, 350-966) so that the released control mass visibly
    softens the drop impact: drop CBA passive 3.6 % below fixed (at 966: 0.7 %); below about
    200 the passive body rings and drop CBA turns the other way.
control_mass_friction_n:
  value: 2.0
  unit: N
  provenance: estimated
  note: Coulomb friction of the control mass carriage on its rail (preloaded ball carriage).
body_guide_friction_n:
  value: 3.0
  unit: N
  provenance: estimated
  note: >-
    Coulomb friction of the body's two pairs of linear ball-bearing carriages (line 3960);
    about 0.75 N per preloaded carriage.
tire_stiffness_n_per_m:
  value: 131691.0
  unit: N/m
  provenance: fitted
  bounds: [30000.0, 200000.0]
  note: >-
    kt of the small pneumatic tire on the platform. Full scale kt/ms = 210000/315 = 667 1/s^2
    would give 27 kN/m at 40 kg; small tires at rig pressure are stiffer per kg.
tire_damping_n_s_per_m:
  value: 16.8269
  unit: N s/m
  provenance: fitted
  bounds: [5.0, 200.0]
  note: bt, tire hysteresis as an equivalent viscous damper.
gravity_m_per_s2:
  value: 9.81
  unit: m/s^2
  provenance: given
  note: standard gravity.

# ---------------------------------------------------------------- road generator
crank_radius_m:
  value: 0.010
  unit: m
  provenance: estimated
  note: >-
    rc of the slider-crank (line 3968: "a simple slider-crank mechanism"): 20 mm stroke, the
    8 cm full-scale bump of section 4.2.5.1 scaled 1:4 in height, kept small for the 49:1 drive.
rod_length_m:
  value: 0.10
  unit: m
  provenance: estimated
  note: lc, connecting rod; rc/lc = 0.1 keeps the second harmonic of r(phi) at 10 %.
crank_rest_angle_rad:
  value: 3.141592653589793
  unit: rad
  provenance: estimated
  note: >-
    Crank angle of the start state: bottom dead centre, where the tire load exerts no torque
    and a perturbation is restored by gravity (phi = 0 is top dead centre, r = +rc).
crank_inertia_kg_m2:
  value: 0.01
  unit: kg m^2
  provenance: estimated
  note: Crank disc/arm and connecting rod about the crank axis (steel disc 150 mm, 15 mm).
gear_ratio:
  value: 49.0
  unit: '1'
  provenance: given
  note: 'Line 3969: "geared down to a ratio of 49:1 using CMI gear head P/N 34EP049".'
gear_efficiency:
  value: 0.90
  unit: '1'
  provenance: estimated
  note: >-
    Two-stage planetary gearhead, forward drive (about 0.95 per stage). No CMI 34EP049 data
    sheet was available here: 0.85-0.95 is the range catalogues give for two-stage planetaries
    at rated load (lower at light load and low temperature); the what-if study
    (rig reproduce drive-what-if) runs both ends. To confirm on the lab's gearhead (input and
    output torque at one speed).
gear_input_inertia_kg_m2:
  value: 0.00005
  unit: kg m^2
  provenance: estimated
  note: Inertia of the gearhead's input stage seen at the motor shaft (NEMA-34 planetary).
motor_rotor_inertia_kg_m2:
  value: 0.00046
  unit: kg m^2
  provenance: estimated
  note: >-
    Rotor of the SM3440D (NEMA 34, four-stack class). From memory of Animatics' SM34xx data,
    not checked against a datasheet here: rotor inertia of order 4-5e-4 kg m^2. Reflected through
    49^2 = 2401 it dominates the crank's inertia (about 1.2 kg m^2).
motor_torque_constant_nm_per_a:
  value: 0.15
  unit: N m/A
  provenance: estimated
  note: >-
    Kt = Ke (SI) = bus voltage / no-load speed = 48 V / 325 rad/s. Motor current is reported as
    torque / Kt.
motor_peak_torque_nm:
  value: 7.0
  unit: N m
  provenance: estimated
  note: >-
    Peak (current-limited) shaft torque of the SM3440D. From memory, unverified: continuous
    about 2.5-3 N m, peak about 7-9 N m for the SM3440 class; the lead's software limit is 3 N m.
motor_no_load_speed_rad_s:
  value: 507.459
  unit: rad/s
  provenance: fitted
  bounds: [300.0, 550.0]
  note: >-
    No-load speed at the drive's bus voltage. From memory of Animatics SM34xx torque curves
    (unverified, no datasheet available here): 3000-5000 rpm at 48 V, i.e. 300-520 rad/s.
    The back-EMF limit, not friction, sets the crank speed at the sine test's torque: through
    49:1 the crank turns at most 6.1-10.6 rad/s (1.0-1.7 Hz). It is fitted inside that span
    because the crank frequency relative to the body mode decides the sine CBA.
motor_winding_resistance_ohm:
  value: 0.6
  unit: ohm
  provenance: estimated
  note: >-
    Sets the slope of the voltage limit near no-load speed: torque available at motor speed w
    is Kt (V - Kt w) / R with V = Kt w_nl (the back-EMF limit of the torque curves).
motor_drive_model:
  value: 0.0
  unit: '1'
  provenance: estimated
  note: >-
    The drive's torque law (sim_backend.actuators.drive_torque_nm, docs/physics-model.md
    section 12), a code: 0 = current_loop, 1 = back_emf_limited. The dissertation (line 3977)
    says only "actuated by a constant torque from the DC motor"; a torque mode that is a current
    loop (0) makes that torque at any speed up to the voltage limit, where the back-EMF then
    limits the current. Animatics' own description of the SmartMotor's torque mode ("open loop
    directional control of power to the motor windings ... In a static condition, force applied
    will be proportional to commanded torque") reads as a PWM-duty (voltage) command, law 1:
    the command is the stall torque and the torque falls by Kt^2/R per rad/s of motor speed.
    Which one the lab's SM3440D firmware runs must be confirmed on the motor (a locked-rotor and
    a free-running test at one command tell them apart).
gear_mesh_order:
  value: 49.0
  unit: 1/rev
  provenance: estimated
  note: >-
    Order (per crank revolution) of the drive's dominant transmission error. Not measured; the
    candidates of a 49:1 two-stage planetary are 3 (output planet pass), 21 (first-stage planet
    pass), 49 (once per motor revolution: shaft/coupling run-out, sun-gear eccentricity) and
    72 (output ring mesh of a 12/30/72-tooth 7:1 stage). 49 is taken: it puts the road's
    high-frequency content (about 80 Hz at 1.6 Hz crank) above the wheel-hop mode, where the
    wheel moves against the road (TDA gain above 1). Must be an integer (the crank angle wraps).
gear_transmission_error_rad:
  value: 0.000320549
  unit: rad
  provenance: fitted
  bounds: [0.00002, 0.0009]
  note: >-
    Amplitude of the output stage's transmission error at its mesh order (the crank runs at
    phi + te sin(z phi)). Economy planetary gearheads have 1-3 arcmin (3-9e-4 rad) of
    transmission error and backlash. Tiny in angle, it moves the slider by dr/dphi x te and,
    at about 80 Hz, gives road accelerations of order 1 m/s^2 the body does not follow.
crank_viscous_friction_nm_s_per_rad:
  value: 2.04314
  unit: N m s/rad
  provenance: fitted
  bounds: [0.3, 4.0]
  note: >-
    Viscous losses referred to the crank: gearhead churning and motor bearings, about
    0.15 N m at 3000 rpm at the motor shaft = 4.6e-4 N m s/rad x 49^2 = 1.1 N m s/rad. The
    bounds 0.3-4.0 are 0.04-0.5 N m of no-load running torque at 3000 rpm at the motor shaft,
    the span of economy NEMA-34 planetaries (not from a CMI data sheet: to confirm by a coast-down
    of the lab's drive).
crank_coulomb_friction_nm:
  value: 2.0
  unit: N m
  provenance: estimated
  note: >-
    Coulomb losses referred to the crank: gear mesh, seals, crank and rod bearings
    (0.045 N m at the motor shaft x 49).
platform_mass_kg:
  value: 1.98362
  unit: kg
  provenance: fitted
  bounds: [1.0, 4.0]
  note: Slider with the road platform plate and the road accelerometer (aluminium plate and block).
platform_stiffness_n_per_m:
  value: 511920.0
  unit: N/m
  provenance: fitted
  bounds: [150000.0, 2000000.0]
  note: >-
    Compliance between the crank's kinematic slider position and the platform surface (rod and
    pins, crank bearings, the frame under the generator): 1 mm under the rig's 470 N weight at
    5e5 N/m. Gives the platform mode the road accelerometer rings at (about 80 Hz).
platform_damping_n_s_per_m:
  value: 118.262
  unit: N s/m
  provenance: fitted
  bounds: [20.0, 1500.0]
  note: Damping of that compliance (bolted joints, bearings).
platform_pin_clearance_m:
  value: 0.0001
  unit: m
  provenance: estimated
  note: >-
    Half of the total play in the crank pin, wrist pin and gear backlash seen at the slider
    (+-0.1 mm dead band): the platform can lift off and rattle when the tire unloads. The
    gearhead's share: economy two-stage planetaries are sold with 10-20 arcmin of backlash at
    the output (class figure, not a CMI data sheet; to confirm on the lab's gearhead), i.e.
    +-1.5-2.9e-3 rad, +-15-29 um at the slider through rc = 10 mm: a third or less of this
    dead band, the rest being the pins.
platform_guide_friction_n:
  value: 10.0479
  unit: N
  provenance: fitted
  bounds: [0.5, 30.0]
  note: >-
    Coulomb friction of the slider in its guides (plain or preloaded linear guide with a
    lateral load from the rod angle). It reverses at each dead centre and kicks the platform
    mode: the main source of road acceleration at frequencies the body does not follow.
friction_smoothing_speed_m_per_s:
  value: 0.0005
  unit: m/s
  provenance: numerical
  note: >-
    Coulomb friction F_c sign(v) is smoothed as F_c v / (|v| + v_s) (for the crank v_s / 0.01 m
    = 0.05 rad/s); integrated implicitly in the sliding velocity (platform, control mass), so a
    friction reversal is sharp (a stick-slip kick) yet stable, and a released rig settles
    exactly on its static equilibrium (no stiction band).

# ---------------------------------------------------------------- fixtures and servos
strut_lock_speed_m_per_s:
  value: 0.02
  unit: m/s
  provenance: estimated
  note: >-
    The strut lock servo moves the control mass to the commanded position at most this fast
    (then holds it rigidly).
servo_gain_1_per_s:
  value: 20.0
  unit: 1/s
  provenance: numerical
  note: >-
    Velocity of a position servo (strut lock, drop fixture) = clip(gain x error, +-speed): a
    50 ms exponential approach at the end of a move.
lift_speed_m_per_s:
  value: 0.1
  unit: m/s
  provenance: estimated
  note: Speed at which the drop fixture lifts or lowers the body.

# ---------------------------------------------------------------- integration
integration_rate_hz:
  value: 5000.0
  unit: Hz
  provenance: numerical
  note: >-
    Fixed internal step of the semi-implicit Euler integrator (the DAQ's 5 kHz). Highest mode
    about 91 Hz (platform against wheel) with the fitted values: omega h = 0.11. See docs/physics-model.md.
