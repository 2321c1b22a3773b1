"""Named, lazily imported plug-ins (backends, control cases), extensible by entry points.

As python-can registers its interfaces: a table of built-in names to ``"module:attribute"``
targets, imported only when asked for, plus whatever installed packages declare under an
entry-point group.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from rig.errors import BackendUnavailable


class Registry:
    """Names to lazily imported objects.

    Parameters
    ----------
    kind : str
        What is registered, for messages ("backend", "case").
    builtins : dict of str to str
        Built-in names and their ``"package.module:Attribute"`` targets.
    group : str
        The entry-point group third-party packages register under.
    """

    def __init__(self, kind: str, builtins: dict[str, str], group: str):
        self.kind = kind
        self.builtins = builtins
        self.group = group

    def names(self) -> list[str]:
        """Every registered name, built-in and from entry points, sorted."""
        names = set(self.builtins)
        names.update(ep.name for ep in entry_points(group=self.group))
        return sorted(names)

    def load(self, name: str):
        """Import and return what is registered under ``name``.

        Raises
        ------
        BackendUnavailable
            Nothing is registered under ``name`` (the message lists what is).
        """
        target = self.builtins.get(name)
        if target is None:
            for ep in entry_points(group=self.group):
                if ep.name == name:
                    try:
                        return ep.load()
                    except Exception as err:  # noqa: BLE001 - a broken plug-in (any import-time error): one line
                        raise BackendUnavailable(
                            f"{self.kind} {name!r} (entry point {ep.value!r} of group {self.group}) "
                            f"cannot be loaded: {type(err).__name__}: {err}") from None
            raise BackendUnavailable(f"unknown {self.kind} {name!r}; available: {', '.join(self.names())}")
        module_name, _, attr = target.partition(":")
        return getattr(importlib.import_module(module_name), attr)
