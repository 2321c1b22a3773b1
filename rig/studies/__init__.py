"""Studies of the dissertation: reproduce, fit, sweeps, frequency response, the fault campaign, bench."""
