"""The sweep's figure (issue 15): no empty panels, a curve zero everywhere named in its legend
instead of vanishing from a log axis, axis titles in words with units, plain tick labels."""

from rig.studies.sweep import sweep_figure

FREQ = [1.0, 2.0, 5.0, 10.0]
CURVES = [
    {"label": "passive", "frequency_hz": FREQ,
     "values": {"body_accel": [10.0, 40.0, 90.0, 30.0], "control_mass_travel_m": [0.0, 0.0, 0.0, 0.0],
                "vertical_force_rms_n": [None, None, None, None]}},
    {"label": "skyhook", "frequency_hz": FREQ,
     "values": {"body_accel": [8.0, 20.0, 50.0, 25.0], "control_mass_travel_m": [0.01, 0.02, 0.01, 0.005],
                "vertical_force_rms_n": [None, None, None, None]}},
]
NAMES = ["body_accel", "control_mass_travel_m", "vertical_force_rms_n"]


def legend(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_a_value_without_numbers_gets_no_panel():
    fig = sweep_figure(CURVES, NAMES)
    assert [ax.get_title() for ax in fig.axes] == ["car body acceleration", "control mass travel"]


def test_a_curve_zero_everywhere_is_named_in_the_legend_on_a_log_axis():
    travel = sweep_figure(CURVES, NAMES).axes[1]
    assert legend(travel) == ["passive (zero at every point: not drawn on the log axis)", "skyhook"]
    linear = sweep_figure(CURVES, NAMES, loglog=False).axes[1]
    assert legend(linear) == ["passive", "skyhook"]  # drawn: a linear axis shows a zero


def test_axes_are_titled_in_words_with_units_and_ticks_are_plain_numbers():
    fig = sweep_figure(CURVES, NAMES)
    body, travel = fig.axes
    assert body.get_ylabel() == "car body acceleration gain [(m/s^2)/m]"
    assert travel.get_ylabel() == "control mass travel [m]"
    assert travel.get_xlabel() == "road excitation frequency [Hz]"
    fig.canvas.draw()
    labels = [t.get_text() for t in travel.get_xticklabels() if t.get_text()]
    assert labels and all("10^" not in t and "$" not in t for t in labels)
    assert {"1", "10"} <= set(labels)
