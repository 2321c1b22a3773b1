"""The rig application: config, backends, the run engine, experiments, recorder, analysis, CLI."""

__version__ = "0.1.0"
