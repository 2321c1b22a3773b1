"""Hardware protocols of the rig: the CAN bus, the rig's CAN protocol (DBC), device drivers for
the road motor and the control strut, and the DAQ streaming interface.

Knows nothing about simulation or experiments (see docs/architecture.md).
"""
