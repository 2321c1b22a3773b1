"""The ``rig`` console script's entry point: the early signal handlers
(:mod:`rig.cli.early`) go in before the imports of :mod:`rig.cli.main`, which take time."""

from rig.cli.early import install_early_exit

install_early_exit()

from rig.cli.main import main  # noqa: E402  (after the handlers, on purpose)

__all__ = ["main"]
