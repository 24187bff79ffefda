"""Census of what adding a manifold or a shape touches (issue 12's "measured, not asserted").

Counts, over ``geocbf_spec/`` outside the modules that own the names (``manifolds/`` for
manifold names, and a composite body's own spec module, e.g. ``spec/se3.py``, for its name:
the modules named by a ``spec_module=`` of a body entry in ``manifolds/``; ``shapes/`` for
shape names):

* string constants naming a manifold (``"R3"``, ``"S2"``, ``"SO3"``) that are not docstrings,
  and how many of them sit in a comparison (``==``, ``!=``, ``in``);
* comparisons against a shape name (``"ball"``, ``"halfspace"``, ...);
* ``isinstance`` tests against a manifold class;
* integer constants ``3`` (an over-count of hard-coded input/point dimensions: it also counts
  legitimate 3s such as RK4's stage count; the number to watch is the change) and ``6`` (an
  SE3 body's input dimension) outside ``manifolds/``.

Run: ``python benchmarks/census.py [ROOT] [-v]`` (ROOT defaults to the repository of this file;
``-v`` also lists the manifold names, 3s and 6s per file). It reads source only (no import), so
it can census an old checkout too.
"""

from __future__ import annotations

import ast
import sys
from collections import Counter
from pathlib import Path

MANIFOLDS = {"R3", "S2", "SO3", "SE3"}
SHAPES = {"ball", "halfspace", "ellipsoid", "cylinder", "pointing", "speed", "separation"}
CLASSES = {"R3Manifold", "S2Manifold", "SO3Manifold", "R3", "S2", "SO3"}


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr):
            v = body[0].value
            if isinstance(v, ast.Constant) and isinstance(v.value, str):
                ids.add(id(v))
    return ids


def _body_spec_modules(root: Path) -> set[str]:
    """The composite bodies' own spec modules (``spec_module="..."`` of the body entries in
    ``manifolds/``), as paths relative to the package."""
    out = set()
    for path in (root / "geocbf_spec" / "manifolds").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.keyword)
                and node.arg == "spec_module"
                and isinstance(node.value, ast.Constant)
                and isinstance(node.value.value, str)
            ):
                out.add(node.value.value.split(".", 1)[-1].replace(".", "/") + ".py")
    return out


def census(root: Path) -> Counter[str]:
    """The counts for the package under ``root/geocbf_spec``."""
    c: Counter[str] = Counter()
    body_modules = _body_spec_modules(root)
    for path in sorted((root / "geocbf_spec").rglob("*.py")):
        rel = path.relative_to(root / "geocbf_spec").as_posix()
        tree = ast.parse(path.read_text())
        docs = _docstrings(tree)
        own_manifold = rel.startswith("manifolds/") or rel in body_modules
        own_shape = rel.startswith("shapes/")
        compared: set[int] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Compare):
                for operand in [node.left, *node.comparators]:
                    for sub in ast.walk(operand):
                        compared.add(id(sub))
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and id(node) not in docs:
                v = node.value
                if isinstance(v, str) and v in MANIFOLDS and not own_manifold:
                    c["manifold-name constants"] += 1
                    c[f"  {v} in {rel}"] += 1
                    if id(node) in compared:
                        c["manifold-name comparisons"] += 1
                if isinstance(v, str) and v in SHAPES and not own_shape and id(node) in compared:
                    c["shape-name comparisons"] += 1
                if type(v) is int and v == 3 and not own_manifold:
                    c["integer 3 outside manifolds/"] += 1
                    c[f"  3 in {rel}"] += 1
                if type(v) is int and v == 6 and not own_manifold:
                    c["integer 6 outside manifolds/"] += 1
                    c[f"  6 in {rel}"] += 1
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name)
                and node.func.id == "isinstance"
                and len(node.args) == 2
                and not own_manifold
            ):
                names = {n.id for n in ast.walk(node.args[1]) if isinstance(n, ast.Name)}
                names |= {n.attr for n in ast.walk(node.args[1]) if isinstance(n, ast.Attribute)}
                if names & CLASSES:
                    c["isinstance on a manifold class"] += 1
    return c


def main() -> None:
    args = [a for a in sys.argv[1:] if a != "-v"]
    root = Path(args[0]) if args else Path(__file__).resolve().parents[1]
    c = census(root)
    for key in sorted(c, key=lambda k: (k.startswith("  "), k)):
        if not key.startswith("  ") or "-v" in sys.argv:
            print(f"{key:<40} {c[key]}")


if __name__ == "__main__":
    main()
