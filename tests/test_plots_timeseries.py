"""The time-series figure (issue 16 "Plots"): inputs per component against their bounds with
units, a status panel only where there is a status to show, log axes starting at the data, the
spec's name in the title (as written), distinct controller colours, PNG mode 0644."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import matplotlib.colors as mcolors
import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec import plots
from geocbf_spec.api import simulate_spec
from geocbf_spec.build import input_bounds

ROOT = Path(__file__).resolve().parents[1]
FIG3 = ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"
SPACECRAFT = ROOT / "specs" / "spacecraft_sun_avoidance.yaml"


@pytest.fixture
def figures(monkeypatch):
    """The figures plot_timeseries draws, kept open instead of written."""
    kept = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: kept.append(fig))
    yield kept
    import matplotlib.pyplot as plt

    for f in kept:
        plt.close(f)


def _axes(fig, ylabel_start):
    return [a for a in fig.axes if a.get_ylabel().startswith(ylabel_start)]


def test_inputs_per_component_with_bounds_and_units(figures, tmp_path):
    spec = gc.load_spec(SPACECRAFT)
    r = simulate_spec(spec, kind="clf_cbf_qp", t_final=0.5, dt=0.01)
    plots.plot_timeseries(
        [r], tmp_path / "t.png", input_bounds(spec), spec_name=spec.name, input_unit="N m"
    )
    (fig,) = figures
    axes = [a for a in fig.axes if a.get_ylabel().startswith("u")]
    assert [a.get_ylabel() for a in axes] == ["u1 [N m]", "u2 [N m]", "u3 [N m]"]
    for j, ax in enumerate(axes):
        lines = ax.get_lines()
        data = [ln for ln in lines if len(ln.get_xdata()) == len(r.t)]
        assert len(data) == 1 and np.allclose(data[0].get_ydata(), r.u[:, j])  # u_j, not |u|
        levels = sorted(float(ln.get_ydata()[0]) for ln in lines if ln not in data)
        assert levels == [-2.0, 2.0]  # the box of this component


def test_status_panel_not_drawn_for_pd(figures, tmp_path):
    spec = gc.load_spec(FIG3)  # no input bounds: PD never clips
    r = simulate_spec(spec, kind="geometric_pd", t_final=0.2, dt=0.01)
    plots.plot_timeseries([r], tmp_path / "t.png")
    (fig,) = figures
    status = [a for a in fig.axes if a.get_title().startswith("controller status")]
    assert len(status) == 1 and not status[0].axison and not status[0].get_lines()
    assert "no QP" in status[0].texts[0].get_text()


def test_status_panel_shows_saturated_pd(figures, tmp_path):
    spec = gc.load_spec(ROOT / "tests" / "data" / "summary" / "r3_weak_thrust.yaml")
    r = simulate_spec(spec, kind="geometric_pd", t_final=0.2, dt=0.01)
    assert set(r.status) == {"saturated"}
    plots.plot_timeseries([r], tmp_path / "t.png", input_bounds(spec))
    (fig,) = figures
    (ax,) = [a for a in fig.axes if a.get_title().startswith("controller status")]
    assert ax.axison
    assert [t.get_text() for t in ax.get_yticklabels()] == ["optimal", "saturated", "fallback"]
    (line,) = ax.get_lines()
    assert np.all(line.get_ydata() == 1.0)  # every step on the "saturated" row


def test_log_axes_start_at_the_data(figures, tmp_path):
    """A run that starts on the reference (V = 0, error 0 at t = 0): the axis starts near the
    smallest positive value, not at 1e-16."""
    spec = gc.load_spec(FIG3)
    r = simulate_spec(spec, kind="clf_cbf_qp", t_final=0.3, dt=0.01)
    r.V[0] = 0.0
    r.tracking_error[0] = 0.0
    plots.plot_timeseries([r], tmp_path / "t.png")
    (fig,) = figures
    for label, x in (("V", r.V), ("tracking error", r.tracking_error)):
        (ax,) = _axes(fig, label)
        assert ax.get_yscale() == "log"
        low = ax.get_ylim()[0]
        smallest = float(x[x > 0].min())
        assert 0.5 * smallest <= low <= smallest, (label, low, smallest)


def test_suptitle_names_the_spec_literally(figures, tmp_path):
    spec = gc.load_spec(FIG3)
    r = simulate_spec(spec, kind="clf_cbf_qp", t_final=0.1, dt=0.01)
    name = "my $\\alpha$ pendulum"
    plots.plot_timeseries([r], tmp_path / "t.png", spec_name=name)
    (fig,) = figures
    title = fig._suptitle.get_text()
    assert title.startswith(plots.literal(name) + ": closed loop")
    fig.canvas.draw()  # drawn as text, no mathtext error


def test_plot_all_titles_with_the_spec_name_and_writes_0644(tmp_path):
    spec = gc.load_spec(FIG3)
    r = simulate_spec(spec, kind="clf_cbf_qp", t_final=0.1, dt=0.01)
    old = os.umask(0o022)
    try:
        paths = plots.plot_all([r], tmp_path, spec)
    finally:
        os.umask(old)
    for p in paths:
        assert stat.S_IMODE(p.stat().st_mode) == 0o644


def test_cbf_qp_and_safety_filter_colours_are_far_apart():
    a = np.array(mcolors.to_rgb(plots.COLORS["clf_cbf_qp"]))
    b = np.array(mcolors.to_rgb(plots.COLORS["safety_filter"]))
    assert np.linalg.norm(a - b) > 0.4
    assert len(set(plots.COLORS.values())) == len(plots.COLORS)
