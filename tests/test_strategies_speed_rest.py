"""Regression: ``boundary_states`` puts a ``speed`` constraint's ``h`` on its boundary from a
state at rest (``dh/dv = -2 v = 0`` there). Newton from the small kick off the critical point
overshot to ``|v| ~ vmax^2 / (2 * kick)`` and eight steps did not come back, so the state stayed
at rest (``h = vmax^2``) and ``test_state_strategies_keep_their_promises`` failed whenever
hypothesis drew ``v = 0`` for ``rate_limit`` of ``specs/spacecraft_sun_avoidance.yaml`` (as it
did once another module's constants were in its pool)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from geocbf_spec import load_spec
from geocbf_spec.testing import SpecHarness

SPEC = Path(__file__).resolve().parents[1] / "specs" / "spacecraft_sun_avoidance.yaml"


def test_h_to_leaves_rest_for_a_speed_limit():
    ss = SpecHarness(load_spec(SPEC)).strategies
    i = ss.cs.names.index("rate_limit")
    q, v = np.diag([1.0, -1.0, -1.0]), np.zeros(3)
    tau = 5e-4
    v2 = ss._h_to(i, q, v, 0.0, tau)
    h = ss.gh_of(q, v2, 0.0)[1]
    assert abs(h[i] - tau) <= 1e-3 * tau and ss.in_C(q, v2, 0.0)
    assert np.isclose(np.linalg.norm(v2), np.sqrt(0.6**2 - tau), rtol=1e-6)
