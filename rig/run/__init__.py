"""Running a test: the engine, the pure supervisor, the latch, backends, cases, experiments, the runner."""
