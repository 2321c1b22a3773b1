"""What every sub-command shares: the one-line argparse, the exit codes, ``--param`` flags, and
the one ``args -> config`` function (:func:`config_from_args`)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from rig.cli.early import EXIT_INTERRUPTED  # noqa: F401 - one of the CLI's exit codes, kept with the others here
from rig.config import RigConfig, load_config
from rig.errors import RigConfigError
from rig.run.names import check_names

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message):  # noqa: D401 - argparse's hook
        self.exit(EXIT_USAGE, f"rig: error: {message} (see '{self.prog} --help')\n")


#: Test-specific flags: flag attribute -> (tests it applies to, key under tests.<test>).
TEST_FLAGS = {
    "torque": (("sine",), "torque_nm"),
    "height": (("drop", "bump", "hump"), "height_m"),
    "speed": (("bump", "hump", "random_road"), "speed_mps"),
    "length": (("bump", "random_road"), "length_m"),
    "road_class": (("random_road",), "road_class"),
    "frequency": (("road_sine",), "frequency_hz"),
    "amplitude": (("road_sine",), "amplitude_m"),
    "cycles": (("road_sine",), "cycles"),
}
#: The key ``--duration`` sets, per test.
DURATION_KEY = {"sine": "duration_s", "drop": "record_s", "bump": "record_s", "hump": "record_s"}


def _name_limits(path: Path) -> tuple[int, int]:
    """``(NAME_MAX, PATH_MAX)`` of the file system the path would land on (255, 4096 if unknown)."""
    folder = path.parent
    while folder != folder.parent:
        try:
            if folder.is_dir():
                break
        except OSError:  # this very name may be the one too long
            pass
        folder = folder.parent
    try:
        return os.pathconf(folder, "PC_NAME_MAX"), os.pathconf(folder, "PC_PATH_MAX")
    except (OSError, ValueError):
        return 255, 4096


def check_output_name(path, flag: str = "--out") -> None:
    """Refuse an output path the file system cannot hold, before anything runs.

    Parameters
    ----------
    path : str or path or None
        The path given with ``flag``; ``None``: nothing to check.
    flag : str
        The flag that named it, for the message.

    Raises
    ------
    RigConfigError
        A component of the path is longer than the file system's ``NAME_MAX`` (255 bytes on
        most), or the whole path longer than its ``PATH_MAX``: one line naming the flag.
    """
    if path is None:
        return
    path = Path(path)
    name_max, path_max = _name_limits(path.absolute())
    for part in path.parts:
        if len(os.fsencode(part)) > name_max:
            raise RigConfigError(f"{flag}: the name {part[:40]}... is {len(os.fsencode(part))} bytes, longer than "
                                 f"the file system allows ({name_max})")
    if len(os.fsencode(path.absolute())) >= path_max:
        raise RigConfigError(f"{flag}: the path is longer than the file system allows ({path_max} bytes)")


def parse_parameters(items) -> dict[str, float]:
    """``--param NAME=VALUE`` flags as a dict of floats.

    Parameters
    ----------
    items : list of str or None
        The flags' values, ``"NAME=VALUE"`` each (the value in the parameter's unit).

    Raises
    ------
    RigConfigError
        One line naming the bad flag.
    """
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise RigConfigError(f"--param {item!r}: expected NAME=NUMBER, e.g. "
                                 "skyhook_damping_n_s_per_m=2500") from None
    return out


def config_from_args(args: argparse.Namespace, *, test: str | None = None, model: str | None = None,
                     force_elements: str | None = None) -> RigConfig:
    """The resolved, checked config of a command: the default, ``--config FILE``, then the flags.

    The one place where flags become config keys: ``--seed``, ``--realtime``, ``--model``,
    ``--force-elements`` (``sim.*``), and for ``test`` its own flags (``--torque``, ``--height``,
    ``--duration``, ...: ``tests.<test>.*``). A bad value is reported as the flag's fault
    (``--height: ... (tests.drop.height_m)``), and the names the config refers to (backend,
    cases under ``controllers``) are checked (:func:`rig.run.names.check_names`).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line; missing attributes count as flags not given.
    test : str, optional
        The test whose flags apply (``rig run``'s positional test); ``None``: no test flags.
    model, force_elements : str, optional
        ``sim.model`` / ``sim.force_elements`` set by the command itself (``rig reproduce``'s
        vehicle runs), over ``--model`` / ``--force-elements``.

    Raises
    ------
    RigConfigError
        A bad file, key or value, or a flag given to a test it does not apply to.
    UnknownName
        An unknown ``sim.model``, backend or case.
    """
    overrides: dict = {}
    flags: dict[str, str] = {}  # key path -> the flag that set it, for the error message

    def put(section: str, key: str, value, flag: str) -> None:
        overrides.setdefault(section, {})[key] = value
        flags[f"{section}.{key}"] = flag

    model = model if model is not None else getattr(args, "model", None)
    force_elements = force_elements if force_elements is not None else getattr(args, "force_elements", None)
    if getattr(args, "seed", None) is not None:
        put("sim", "seed", args.seed, "--seed")
    if getattr(args, "realtime", False):
        put("sim", "realtime", True, "--realtime")
    if model is not None:
        put("sim", "model", model, "--model")
    if force_elements is not None:
        put("sim", "force_elements", force_elements, "--force-elements")
    if test is not None:
        values = {}
        for flag, (flag_tests, key) in TEST_FLAGS.items():
            value = getattr(args, flag, None)
            if value is None:
                continue
            if test not in flag_tests:
                raise RigConfigError(f"--{flag} applies to the {' and '.join(flag_tests)} test"
                                     f"{'s' if len(flag_tests) > 1 else ''}, not to {test}")
            values[key] = value
            flags[f"tests.{test}.{key}"] = f"--{flag.replace('_', '-')}"
        if getattr(args, "duration", None) is not None:
            if test not in DURATION_KEY:
                raise RigConfigError(f"--duration does not apply to {test} (use --cycles)")
            values[DURATION_KEY[test]] = args.duration
            flags[f"tests.{test}.{DURATION_KEY[test]}"] = "--duration"
        if values:
            overrides["tests"] = {test: values}
    path = getattr(args, "config", None)
    try:
        config = load_config(path, overrides)
    except RigConfigError as err:  # a bad flag value is the flag's fault, not the file's
        text = str(err)
        for key, flag in flags.items():
            marker = f": {key}: "
            if marker in text:
                raise RigConfigError(f"{flag}: {text.split(marker, 1)[1]} ({key})") from None
        raise
    return check_names(config, str(Path(path)) if path is not None else "config")
