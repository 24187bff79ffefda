"""R3's singular set D_CBF (the constraint centres) is audited by ``verify`` like S2's and SO3's.

Before the manifold registry, verify's per-manifold label switch named R3's second component
"centre" as well, and the skip meant for it matched both passes: R3 reports listed no D_CBF
component, so a keep-inside ball whose centre row is infeasible at speed passed unnoticed.
"""

from __future__ import annotations

from pathlib import Path

import yaml

import geocbf_spec as gc
from geocbf_spec.verify import verify_spec

SPECS = Path(__file__).resolve().parent.parent / "specs"
SMALL = {"samples": 1500, "seed": 0}


def _components(report) -> list[dict]:
    return [c for c in report.data["singular_set"]["components"] if c["set"].startswith("D_CBF")]


def test_fig2_reports_each_centre() -> None:
    spec = gc.load_spec(SPECS / "paper_fig2_point_mass.yaml")
    comps = _components(verify_spec(spec, **SMALL))
    assert [(c["set"], c["component"]) for c in comps] == [
        ("D_CBF,inner_sphere", "centre"),
        ("D_CBF,outer_sphere", "centre"),
    ]
    assert all(c["samples"] > 0 and c["in_C"] == 0 for c in comps)  # both centres lie outside C


def test_keep_inside_centre_too_fast_is_found_on_r3() -> None:
    data = yaml.safe_load((SPECS / "paper_fig2_point_mass.yaml").read_text())
    # one keep-inside ball: at its centre the CBF row is -|v|^2 + mu (gamma b)^3 >= 0 (MATH.md 6),
    # with b = r^2 / 2 = 0.5, gamma = mu = 1: infeasible above |v| = 0.354 < velocity_bound = 3
    data["constraints"] = [
        {"name": "room", "center": [0.0, 0.0, 0.0], "keep": "inside", "radius": 1.0,
         "gamma": 1.0, "mu": 1.0}
    ]  # fmt: skip
    data["initial"] = {"q": [0.5, 0.0, 0.0], "v": [0.0, 0.0, 0.0]}
    report = verify_spec(gc.loads_spec(yaml.safe_dump(data)), **SMALL)
    (comp,) = _components(report)
    assert comp["component"] == "centre" and comp["in_C"] == comp["samples"]
    assert comp["infeasible"] > 0
    assert abs(comp["speed_limit"] - 0.125**0.5) < 1e-12
    assert report.data["verdict"] == "fail"
