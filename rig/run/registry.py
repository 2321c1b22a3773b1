"""Named, lazily imported plug-ins (backends, control cases), extensible by entry points.

As python-can registers its interfaces: a table of built-in names to ``"module:attribute"``
targets, imported only when asked for, plus whatever installed packages declare under an
entry-point group.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from rig.errors import BackendUnavailable, UnknownName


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
        UnknownName
            Nothing is registered under ``name`` (the message lists what is).
        BackendUnavailable
            An entry point registered under ``name`` cannot be loaded (one line naming it).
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
            raise UnknownName(f"unknown {self.kind} {name!r}; available: {', '.join(self.names())}")
        return load_target(target)

    def unknown(self, names) -> list[str]:
        """The names of ``names`` that are not registered, in their order (each once)."""
        known = set(self.names())
        return [n for n in dict.fromkeys(names) if n not in known]


def load_target(target: str):
    """Import the module of a ``"package.module:Attribute"`` target and return the attribute.

    The one lazy import of the plug-ins: a law's or an estimator's module (filterpy, scipy) or a
    backend's is imported only when a run asks for it, so that ``rig --help`` stays fast.
    """
    module_name, _, attr = target.partition(":")
    return getattr(importlib.import_module(module_name), attr)
