"""The run log's topic names, in one place (docs/run-log-format.md documents each topic).

Every module that writes or reads a topic names it through these constants, never as a literal.
"""

DAQ_ACCEL = "/daq/accel"
MOTOR_COMMAND = "/motor/command"
STRUT_COMMAND = "/strut/command"
MOTOR_STATUS = "/motor/status"
STRUT_STATUS = "/strut/status"
CAN_FRAMES = "/can/frames"
SAFETY_EVENT = "/safety/event"
LOOP_TIMING = "/loop/timing"
PHASE = "/phase"
STRUT_SETPOINT = "/strut/setpoint"
STRUT_TRAVEL = "/strut/travel"
STRUT_DRIVE = "/strut/drive"
CONTROLLER_STATE = "/controller/state"
SIM_TRUTH = "/sim/truth"
RUN_SUMMARY = "/run/summary"
