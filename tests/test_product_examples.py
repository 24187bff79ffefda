"""The claims of the product examples (issue 14; ``geocbf_spec/product_examples.py``).

* ``team_swap_8``: 8 point masses swap to the antipodes with a separation for each of the 28
  pairs and ``|u_j| <= 5``: geometric PD collides, the CLF-CBF-QP keeps every pair apart and
  every agent arrives (no deadlock in this run: the solver's rounding breaks the 8-fold tie; a
  small asymmetry in the references makes them arrive sooner);
* ``se3_docking``: the safety filter docks (position and attitude) while keeping out of the
  keep-out sphere, inside the corridor, under the speed limit and away from the Sun, within the
  thruster and torque bounds; geometric PD violates them;
* the S2 pendulum and R3 mass: PD lets the mass meet the bob, the safety filter keeps 0.3 m;
* every run keeps its S2 and SO3 (SE3 attitude) parts on the manifold to 1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest

from geocbf_spec.product_examples import DOCK_PORT, pendulum_and_mass, se3_docking, team_swap
from geocbf_spec.simulate import simulate

SAFE = -1e-9


def run(example, t_final=None, **kw):
    ctrl, q0, v0, T, dt = example(**kw)
    return ctrl, simulate(ctrl, t_final=T if t_final is None else t_final, dt=dt, q0=q0, v0=v0)


def pair_distances(ctrl, res):
    k = ctrl.manifold.size
    P = res.q.reshape(len(res.t), k, 3)
    D = np.linalg.norm(P[:, :, None] - P[:, None, :], axis=-1)
    return D[:, *np.triu_indices(k, 1)]


def arrival_times(ctrl, res, tol=0.05):
    k = ctrl.manifold.size
    err = np.linalg.norm(
        res.q.reshape(len(res.t), k, 3) - ctrl.reference(0.0).p.reshape(k, 3), axis=-1
    )
    out = []
    for i in range(k):
        far = np.flatnonzero(err[:, i] > tol)
        out.append(np.inf if far.size and far[-1] == len(res.t) - 1 else res.t[far[-1] + 1])
    return np.array(out)


def test_team_swap_8_pd_collides():
    ctrl, res = run(team_swap, kind="geometric_pd", t_final=4.0)
    assert ctrl.constraints.size == 28 and ctrl.manifold.input_dim == 24
    assert pair_distances(ctrl, res).min() < 0.1  # they meet in the centre (d = 0.5 required)
    assert res.g.min() < 0


@pytest.mark.parametrize("asymmetry", [0.0, 0.03])
def test_team_swap_8_clf_cbf_qp_keeps_every_pair_apart_and_arrives(asymmetry):
    ctrl, res = run(team_swap, kind="clf_cbf_qp", asymmetry=asymmetry)
    assert res.stop_reason == "completed"
    assert res.g.min() >= SAFE
    assert pair_distances(ctrl, res).min() >= 0.5 - 1e-9
    assert set(res.status) == {"optimal"}
    assert np.abs(res.u).max() <= 5.0 + 1e-9  # the input bounds hold
    arrive = arrival_times(ctrl, res)
    assert np.all(np.isfinite(arrive)), arrive  # nobody deadlocks within 20 s
    assert arrive.max() < 15.0
    if asymmetry:  # measured: all within 9.6 s (12.3 s for the symmetric swap)
        assert arrive.max() < 10.0


def test_se3_docking_safety_filter_docks_safely():
    ctrl, res = run(se3_docking)
    man = ctrl.manifold
    assert man.input_dim == 6 and man.force_frame == "body"
    assert res.stop_reason == "completed" and set(res.status) == {"optimal"}
    assert res.g.min() >= SAFE  # keep-out, corridor, speed, Sun
    lo, hi = ctrl.bounds
    assert np.all(res.u >= lo - 1e-9) and np.all(res.u <= hi + 1e-9)
    assert np.linalg.norm(res.q[-1, :3] - DOCK_PORT) < 1e-3  # docked
    assert res.tracking_error[-1] < 1e-3
    assert res.manifold_error.max() < 1e-9


def test_se3_docking_pd_violates_the_constraints():
    ctrl, res = run(se3_docking, kind="geometric_pd", t_final=15.0)
    gmin = dict(zip(ctrl.constraints.names, res.g.min(axis=0), strict=True))
    assert gmin["keep_out"] < 0 and gmin["sun"] < 0 and gmin["speed_limit"] < 0


def test_pendulum_and_mass_separation_of_the_bob():
    _ctrl, res = run(pendulum_and_mass)
    assert res.g.min() >= SAFE and set(res.status) == {"optimal"}
    assert res.manifold_error.max() < 1e-9
    _, pd = run(pendulum_and_mass, kind="geometric_pd", t_final=2.5)
    assert pd.g.min() < 0  # PD lets the mass meet the bob
