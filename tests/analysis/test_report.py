"""``rig report`` (rig/analysis/report.py): one self-contained HTML page, every figure present
and drawn, no external URL, the identity and outcome of each run, the table of several runs."""

from __future__ import annotations

import hashlib
import re
from html.parser import HTMLParser

import numpy as np
import pytest

from rig.analysis.report import MAX_POINTS_PER_LINE, build_report, envelope
from rig.cli.main import main
from rig.config import load_config
from rig.log.reader import RunLog
from rig.run.runner import run_experiment
from test_spectra import write_synthetic_sine_log

#: 5.5 s of synthetic run at 2 kHz: 11,000 samples a channel, over the 2000 points a line holds.
SHORT = {"excite": (1.0, 5.0), "end_s": 5.5}
STOP = {"time_s": 5.0, "action": "controlled_stop", "reason": "body_accel_g above its hard limit",
        "signal": "body_accel_g", "level": "hard", "value": 6.0, "threshold": 5.0}


class _Page(HTMLParser):
    """Every tag with its attributes, the figures with their SVG sizes, the text."""

    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.figures: dict[str, list[tuple[float, float]]] = {}
        self.svg_text: dict[str, list[str]] = {}
        self._figure = None
        self._depth = 0
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        self.tags.append((tag, attrs))
        if tag == "figure":
            self._figure = attrs.get("data-figure")
            self.figures[self._figure] = []
            self.svg_text[self._figure] = []
        elif tag == "svg" and self._figure is not None:
            size = [float(re.match(r"[\d.]+", attrs.get(k, "0")).group()) for k in ("width", "height")]
            self.figures[self._figure].append(tuple(size))

    def handle_endtag(self, tag):
        if tag == "figure":
            self._figure = None

    def handle_data(self, data):
        self.text.append(data)
        if self._figure is not None:
            self.svg_text[self._figure].append(data)


def _parse(page: str) -> _Page:
    parser = _Page()
    parser.feed(page)
    parser.close()
    return parser


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("report")
    fixed = write_synthetic_sine_log(folder / "fixed.mcap", case="fixed", seed=4, **SHORT)
    passive = write_synthetic_sine_log(folder / "passive.mcap", case="passive", crank_hz=1.7, seed=5,
                                       events=(STOP,), **SHORT)
    return fixed, passive


@pytest.fixture(scope="module")
def page(two_runs):
    return build_report(list(two_runs))


def test_every_figure_is_present_and_drawn(page):
    parsed = _parse(page)
    expected = {f"run-{i}-{kind}" for i in (0, 1) for kind in ("accel", "motor", "strut", "spectra")}
    assert expected | {"overlay-spectra"} == set(parsed.figures)
    for key, svgs in parsed.figures.items():
        assert len(svgs) == 1, key
        width, height = svgs[0]
        assert width > 100 and height > 100, key
    # the time plots carry the phases as markers (their names on the top axis)
    assert "excite" in "".join(parsed.svg_text["run-0-accel"])
    assert "controlled_stop" in "".join(parsed.svg_text["run-1-accel"])  # the safety event


def test_the_page_is_self_contained(page):
    parsed = _parse(page)
    assert "http" not in page and "//" not in re.sub(r"<svg.*?</svg>", "", page, flags=re.S)
    assert not any(tag in ("script", "link", "img", "iframe", "object") for tag, _ in parsed.tags)
    assert not any(name in attrs for _, attrs in parsed.tags for name in ("src",))
    assert not any(attrs.get("href", "#").lstrip("#") and not attrs.get("href", "#").startswith("#")
                   for _, attrs in parsed.tags)
    assert not any(attrs.get("xlink:href", "#")[:1] not in ("#", "") for _, attrs in parsed.tags)


def test_each_run_shows_its_identity_and_outcome(page, two_runs):
    text = " ".join(_parse(page).text)
    for path in two_runs:
        with RunLog.open(path) as log:
            digest = hashlib.sha256(log.config_yaml.encode()).hexdigest()[:12]
            assert digest in text
            assert str(log.seed) in text
    assert "abc123" in text  # git revision
    assert "Stopped: supervisor: body_accel_g above its hard limit at t = 5.000 s" in text
    assert " ".join(text.split()).count("outcome complete") == 1  # the fixed run; the passive one stopped
    assert "body: 0.1 V/g" not in text  # the synthetic config has no DAQ channels: no made-up calibration


def test_several_runs_give_the_rms_gain_table_with_cycle_counts(page):
    text = "".join(_parse(page).text)
    assert "RMS gains (Table 4-1 layout)" in text
    assert re.search(r"Sinusoidal CBA\s+[\d.]+\s+[\d.]+", text) and re.search(r"Sinusoidal TDA\s+[\d.]+\s+[\d.]+", text)
    assert "fixed" in text and "passive" in text
    assert re.search(r"fixed\.mcap\s+sine\s+fixed\s+\d+", text)  # each run's cycle count


def test_envelope_bounds_a_series_and_keeps_its_peaks():
    t = np.arange(1_000_000) / 5000.0
    y = np.sin(2 * np.pi * 1.0 * t)
    y[123_457] = 9.0
    y[765_433] = -7.0
    tt, yy = envelope(t, y)
    assert len(tt) <= MAX_POINTS_PER_LINE
    assert yy.max() == 9.0 and yy.min() == -7.0
    assert np.all(np.diff(tt) >= 0)
    short_t, short_y = envelope(t[:100], y[:100])
    assert np.array_equal(short_y, y[:100])


def test_the_report_size_does_not_grow_with_the_run(page, tmp_path):
    long_run = write_synthetic_sine_log(tmp_path / "long.mcap", excite=(1.0, 14.0), end_s=14.5)
    long_size = len(build_report([long_run]))
    # one run more than twice as long against two runs and their overlay
    assert long_size < 0.6 * len(page)
    assert long_size < 1_000_000


def test_rig_report_writes_a_new_file_and_refuses_to_overwrite(two_runs, tmp_path, capsys):
    out = tmp_path / "report.html"
    assert main(["report", str(two_runs[0]), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert out.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert main(["report", str(two_runs[0]), "--out", str(out)]) == 2  # refused before any log is read
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and "--force" in err and err.count("\n") == 1


def test_rig_report_of_a_missing_log_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "report.html"
    assert main(["report", str(tmp_path / "none.mcap"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and "none.mcap" in err and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.slow
def test_a_vehicle_run_report_has_the_vehicle_figures_and_comfort(tmp_path):
    path = tmp_path / "bump.mcap"
    overrides = {"sim": {"model": "two_dof"}, "tests": {"bump": {"settle_s": 0.2, "lock_s": 0.0, "record_s": 1.5}}}
    run_experiment(load_config(overrides=overrides), "bump", "passive", path)
    parsed = _parse(build_report([path]))
    assert {"run-0-accel", "run-0-vehicle", "run-0-spectra"} <= set(parsed.figures)
    assert all(w > 100 and h > 100 for svgs in parsed.figures.values() for w, h in svgs)
    text = "".join(parsed.text)
    assert "Wk-weighted rms" in text and "VDV" in text and "crest factor" in text
    assert "sensitivity" not in text and "0.1 V/g" in text  # the calibration of the DAQ channels in use
    assert "body: 0.1 V/g, bias 0.0 V, serial -, calibrated -, due - (unrecorded)" in text  # as logged
