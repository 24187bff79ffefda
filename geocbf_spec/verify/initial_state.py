"""The ``initial_state`` check (Prop. 2 (i)): x0 on the manifold and in the interior of C."""

from __future__ import annotations

from typing import Any

from .context import VerifyContext
from .evidence import FAIL, PASS

__all__ = ["initial_state_check"]


def initial_state_check(ctx: VerifyContext) -> dict[str, Any]:
    """The ``initial_state`` check (module doc): its report block."""
    from ..build import initial_state

    q0, v0 = initial_state(ctx.spec)
    man = ctx.manifold
    res = float(man.residual(q0, v0))
    out: dict[str, Any] = {"q": q0.tolist(), "v": v0.tolist(), "manifold_residual": res}
    on = res <= ctx.tol.state_manifold
    if ctx.constraints.size:
        r = ctx.rows(q0, v0)
        out["g"] = r.g.tolist()
        out["h"] = r.h.tolist()
        out["min_g"] = float(r.g.min())
        out["min_h"] = float(r.h.min())
        inside = bool(r.h.min() > 0 and r.g.min() >= 0)
    else:
        out["min_g"] = out["min_h"] = None
        inside = True
    out["on_manifold"] = bool(on)
    out["in_interior"] = inside
    if on and inside:
        out["status"] = PASS
        out["summary"] = "on the manifold, min h > 0, min g >= 0"
    else:
        out["status"] = FAIL
        out["summary"] = (
            f"manifold residual {res:.3g}" if not on else "x0 is not in the interior of C"
        )
    return out
