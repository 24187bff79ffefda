"""The claims of the constraint-shape examples in ``specs/`` (README, docs/tutorials).

Each example is simulated with the controllers it compares, at dt = 5e-3 (the specs use 1e-3;
the minima below agree to about 1e-3 between the two, far from the margins asserted), and the
test checks the outcome the README states: which controller leaves the safe set, when, and
that the safe controllers keep every constraint while reaching the goal.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import geocbf_spec as gc

SPECS = Path(__file__).resolve().parents[1] / "specs"
DT = 5e-3


def _runs(name: str, kinds: tuple[str, ...]) -> dict[str, gc.SimResult]:
    spec = gc.load_spec(SPECS / f"{name}.yaml")
    base = gc.compile_spec(spec)
    return {
        k: gc.simulate(
            base.with_kind(k),
            t_final=spec.simulation.t_final,
            dt=DT,
            q0=spec.initial.q,
            v0=spec.initial.v,
        )
        for k in kinds
    }


def _min_g(run: gc.SimResult, name: str) -> tuple[float, float]:
    j = list(run.constraint_names).index(name)
    g = np.asarray(run.g)[:, j]
    i = int(np.argmin(g))
    return float(g[i]), float(np.asarray(run.t)[i])


@pytest.fixture(scope="module")
def spacecraft() -> dict[str, gc.SimResult]:
    return _runs("spacecraft_sun_avoidance", ("geometric_pd", "clf_cbf_qp", "safety_filter"))


def test_spacecraft_pd_flies_through_the_sun_cone(spacecraft):
    g, t = _min_g(spacecraft["geometric_pd"], "sun_keep_out")
    # g = cos(40 deg) - r.(R b): the boresight comes within ~6 deg of the Sun, about 2.3 s in
    assert g < -0.2 and 1.5 < t < 3.5
    assert spacecraft["geometric_pd"].summary()["final_tracking_error"] < 1e-6


@pytest.mark.parametrize("kind", ["clf_cbf_qp", "safety_filter"])
def test_spacecraft_safe_controllers_go_around_and_arrive(spacecraft, kind):
    run = spacecraft[kind]
    s = run.summary()
    assert s["safe"] and min(s["min_g"]) > 0.05, s["min_g"]
    assert s["infeasible_steps"] == 0
    # no stall against the cone: the relaxed CLF ends within ~1.5 deg, the filter exactly
    assert s["final_tracking_error"] < (0.05 if kind == "clf_cbf_qp" else 1e-6)
    u = np.asarray(run.u)
    assert np.abs(u).max() <= 2.0 + 1e-9  # torque bounds


@pytest.fixture(scope="module")
def drone() -> dict[str, gc.SimResult]:
    return _runs("drone_room", ("geometric_pd", "clf_cbf_qp", "safety_filter"))


def test_drone_pd_hits_the_pillars_and_speeds(drone):
    run = drone["geometric_pd"]
    ga, ta = _min_g(run, "pillar_a")
    gb, tb = _min_g(run, "pillar_b")
    assert ga < 0 and gb < 0 and ta < tb < 3.0  # through pillar a, then pillar b
    gs, _ = _min_g(run, "speed_limit")
    assert gs < -10.0  # |v| far above the 2 m/s limit


@pytest.mark.parametrize("kind", ["clf_cbf_qp", "safety_filter"])
def test_drone_safe_controllers_keep_every_constraint(drone, kind):
    run = drone[kind]
    s = run.summary()
    # the speed row is the closest (|v|^2 <= 4 - 0.06 at this dt; 4 - 0.21 at the spec's 1e-3)
    assert s["safe"] and min(s["min_g"]) > 0.03, s["min_g"]
    g, t = _min_g(run, "intruder")
    assert g < 1.0 and 3.0 < t < 6.0  # the intruder is met (its row is active) and avoided
    assert s["final_tracking_error"] < 0.2


@pytest.fixture(scope="module")
def pendulum() -> dict[str, gc.SimResult]:
    return _runs("pendulum_rotating_keepout", ("geometric_pd", "clf_cbf_qp", "safety_filter"))


def test_pendulum_pd_is_swept_by_the_rotating_cone(pendulum):
    g, t = _min_g(pendulum["geometric_pd"], "rotating_keep_out")
    # PD holds the point; the cone's axis passes over it at t = 2 pi / 0.5 * k + pi / 0.5
    assert g < -0.03 and abs((t - 2 * np.pi) % (4 * np.pi)) < 0.2


@pytest.mark.parametrize("kind", ["clf_cbf_qp", "safety_filter"])
def test_pendulum_safe_controllers_step_aside(pendulum, kind):
    s = pendulum[kind].summary()
    assert s["safe"] and s["min_g"][0] > 0.02, s["min_g"]
    assert s["max_tracking_error"] > 0.2  # it has to leave the reference to let the cone pass
