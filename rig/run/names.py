"""The names a config refers to, checked against the registries that know them.

:mod:`rig.config` validates values but cannot know the plug-ins' names: the backends and the
control cases are registered above it (:mod:`rig.run.backends`, :mod:`rig.run.cases`, and entry
points). :func:`check_names` is the one check of those names, called where a config is read
for use (the CLI's ``args -> config``, naming the user's file) and where a run is assembled
(:func:`rig.run.runner.prepare_run`, for configs built in code).
"""

from __future__ import annotations

from rig.config import RigConfig
from rig.errors import UnknownName
from rig.run.backends import backend_names
from rig.run.cases import case_names, unknown_cases


def check_names(config: RigConfig, source: str = "config") -> RigConfig:
    """Refuse a config naming an unregistered backend, or a case under ``controllers``.

    Parameters
    ----------
    config : RigConfig
        A validated config.
    source : str
        What the message starts with (the user's file, or ``"config"``), as for the config's
        own errors.

    Returns
    -------
    RigConfig
        ``config``, unchanged.

    Raises
    ------
    UnknownName
        One line naming the key and listing the registered names.
    """
    backends = backend_names()
    if config.backend not in backends:
        raise UnknownName(f"{source}: backend: unknown backend {config.backend!r}; "
                          f"available: {', '.join(backends)}")
    unknown = sorted(unknown_cases(config.controllers))
    if unknown:
        raise UnknownName(f"{source}: controllers: unknown case(s) {unknown} (a typo would silently "
                          f"mean the defaults); cases: {', '.join(case_names())}")
    return config
