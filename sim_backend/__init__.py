"""The simulated rig: plant physics, simulated ECUs speaking the rig's DBC on a python-can
``virtual`` bus, a simulated DAQ device, and the virtual clock.

May import ``drivers`` (protocol definition, DAQ interface); never ``rig`` or ``controllers``.
"""
