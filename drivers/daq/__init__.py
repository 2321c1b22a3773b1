"""Streaming analog input: hardware-timed blocks of samples in volts, accelerometer scaling."""
