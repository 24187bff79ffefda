"""Issue 12 item 6 (round 5): verify/core.py and compiler/qp.py split by responsibility.

* every name the two modules held before the split is still importable from them, and is the
  object of the module it moved to (a re-export, not a copy);
* the moved modules import nothing from the facades (no cycle, nothing "upward");
* the sampled feasibility check's shortcuts (CBF rows only, scaled rows of the states in C only)
  give the same numbers as the full analysis, bit for bit;
* the Lipschitz audit's active-row test takes the input dimension from the rows, not a literal 3.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.compiler import qp
from geocbf_spec.verify import core
from geocbf_spec.verify.context import VerifyContext

ROOT = Path(__file__).resolve().parents[1]

# what verify/core.py defined at module level before the split (private helpers used by one
# check only stay private in that check's module)
CORE_NAMES = """VerifySettings plan_text verify_spec PASS FAIL INCONCLUSIVE Array is_finite_real
clopper_pearson_upper binding_names audit_controller recheck_state FALSIFY_WHERE _is_int _is_real
_num _state_json _draw_in_c _at _perturb _rseq _fit_slope _binding_names _audit_controller
_counterexample _falsification _proposal_json _run_feasibility _singular_set _cat_times
_margin_lipschitz _lipschitz _bound_active _switch_kind _closed_loops _loop_stats _initial_state
_certificate _apply_certificate""".split()
QP_NAMES = """FALLBACKS KINDS QP_DEFAULT STATUSES Backend QPData QPResult QPStructure QPTolerances
clf_min_norm Kind Fallback Status BIG OPTIMAL INFEASIBLE INACCURATE ERROR QPWorkspace
QPBackendBase""".split()
VERIFY_PARTS = (
    "settings evidence draws falsification shard_run singular_set closed_loops lipschitz "
    "initial_state certificate"
).split()
QP_PARTS = ("qp_problem", "qp_workspace", "qp_backend_base", "min_norm")


@pytest.mark.parametrize("name", CORE_NAMES)
def test_every_name_of_verify_core_is_still_importable(name):
    assert hasattr(core, name), name


@pytest.mark.parametrize("name", QP_NAMES)
def test_every_name_of_compiler_qp_is_still_importable(name):
    assert hasattr(qp, name), name


def test_the_facades_re_export_the_moved_objects():
    from geocbf_spec.compiler.qp_backend_base import QPBackendBase
    from geocbf_spec.compiler.qp_problem import QPStructure
    from geocbf_spec.verify.closed_loops import loop_stats
    from geocbf_spec.verify.draws import draw_in_c
    from geocbf_spec.verify.settings import VerifySettings

    assert core.VerifySettings is VerifySettings and core._draw_in_c is draw_in_c
    assert core._loop_stats is loop_stats and core.loop_stats is loop_stats
    assert qp.QPStructure is QPStructure and qp.QPBackendBase is QPBackendBase
    assert set(core.__all__) <= set(dir(core)) and set(qp.__all__) <= set(dir(qp))


@pytest.mark.parametrize(
    "path",
    [f"geocbf_spec/verify/{m}.py" for m in VERIFY_PARTS]
    + [f"geocbf_spec/compiler/{m}.py" for m in QP_PARTS],
)
def test_the_moved_modules_do_not_import_their_facade(path):
    tree = ast.parse((ROOT / path).read_text(encoding="utf-8"))
    mods = [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert "core" not in mods and "qp" not in mods, (path, mods)


@pytest.fixture(scope="module")
def fig3_ctx():
    spec = gc.load_spec(str(ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"))
    return VerifyContext(spec, 3)


def test_cbf_only_analysis_gives_the_full_analysis_numbers(fig3_ctx):
    ctx = fig3_ctx
    q, v, t = ctx.domain.timed_states(np.arange(4000))
    full = ctx.analyse(q, v, t)
    part = ctx.analyse(q, v, t, only_in_c=True, clf=False)
    assert 0 < part.in_c.sum() < part.in_c.size  # both kinds of states are in the batch
    np.testing.assert_array_equal(part.in_c, full.in_c)
    np.testing.assert_array_equal(part.phi0_norm, full.phi0_norm)
    for f in ("g", "h", "phi0", "phi1"):
        np.testing.assert_array_equal(getattr(part.rows, f), getattr(full.rows, f))
    inc = full.in_c
    np.testing.assert_array_equal(part.margin.margin[inc], full.margin.margin[inc])
    np.testing.assert_array_equal(part.margin.lam[inc], full.margin.lam[inc])
    assert np.isnan(part.margin.margin[~inc]).all() and (part.margin.lam[~inc] == 0).all()
    assert part.margin.lam.shape == full.margin.lam.shape
    assert np.isnan(part.psi0_norm).all() and np.isfinite(full.psi0_norm).all()


def test_sigma_min_takes_the_input_dimension_from_the_rows():
    from geocbf_spec.verify.lipschitz import _sigma_min

    # three active rows in a 2-D input space are linearly dependent: sigma_min = 0
    A = np.array([[1.0, 0.0], [0.0, 1.0], [np.sqrt(0.5), np.sqrt(0.5)]])
    assert _sigma_min(A) == 0.0
    assert _sigma_min(np.eye(2)) == pytest.approx(1.0)
    assert _sigma_min(np.zeros((0, 2))) is None
