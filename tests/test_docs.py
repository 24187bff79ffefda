"""The documentation: field docs of every spec key (models, JSON Schema, generated reference),
the mkdocs hook, the site's pages and links, and -- where mkdocs is installed -- the strict build.

Adding a spec model or field without an entry in ``geocbf_spec/spec/fielddocs.py`` fails
``test_every_spec_field_has_a_field_doc``, which prints ready-to-fill entries for the missing
ones.
"""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml

from geocbf_spec.spec import fielddocs, models, spec_json_schema
from geocbf_spec.spec.fielddocs import FIELD_DOCS

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _hooks() -> Any:
    spec = importlib.util.spec_from_file_location("geocbf_docs_hooks", DOCS / "hooks.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _schema_properties(schema: dict[str, Any]) -> list[tuple[str, str, dict[str, Any]]]:
    """(owner, key, property schema) of the top level and of every $defs model."""
    out = [("Spec", k, v) for k, v in schema["properties"].items()]
    for name, node in schema.get("$defs", {}).items():
        out += [(name, k, v) for k, v in node.get("properties", {}).items()]
    return out


# ------------------------------------------------------------------------------ field docs


def test_every_spec_field_has_a_field_doc() -> None:
    missing = fielddocs.missing_field_docs()
    stubs = "\n".join(
        f'    ("{c}", "{f}"): _d("what it means", "units", example),' for c, f in missing
    )
    assert not missing, (
        f"{len(missing)} spec field(s) have no description in geocbf_spec/spec/fielddocs.py; "
        f"add to FIELD_DOCS:\n{stubs}"
    )


def test_field_docs_name_only_existing_fields() -> None:
    unknown = fielddocs.unknown_field_docs()
    assert not unknown, f"FIELD_DOCS entries naming no field of any spec model: {unknown}"


def test_field_docs_are_complete_entries() -> None:
    for key, doc in FIELD_DOCS.items():
        assert doc.description.strip() and doc.description.strip()[-1] in ".)", key
        assert doc.units.strip(), key
        assert doc.example is not None or key in {("QP", "input_bounds")}, key


def test_every_schema_property_has_a_description() -> None:
    schema = spec_json_schema()
    props = _schema_properties(schema)
    undescribed = [f"{o}.{k}" for o, k, p in props if not str(p.get("description", "")).strip()]
    assert not undescribed, f"schema properties without a description: {undescribed}"
    assert len(props) >= 90  # every model is reached (94 properties when this was written)


def test_schema_carries_the_field_docs() -> None:
    """Description, units and example of each field are in the schema the CLI prints."""
    schema = spec_json_schema()
    defs = schema["$defs"]
    checked = 0
    for cls in fielddocs.model_classes():
        node = schema if cls.__name__ == "Spec" else defs.get(cls.__name__)
        if node is None:
            continue
        for name, info in cls.model_fields.items():
            prop = node["properties"][info.alias or name]
            doc = FIELD_DOCS[(cls.__name__, name)]
            assert prop["description"] == doc.description, (cls.__name__, name)
            assert prop["units"] == doc.units, (cls.__name__, name)
            assert prop["examples"] == [doc.example], (cls.__name__, name)
            checked += 1
    assert checked == len(FIELD_DOCS) - len(fielddocs.awaited_field_docs())


def test_model_fields_carry_the_field_docs() -> None:
    awaited = set(fielddocs.awaited_field_docs())
    for (cls_name, field), doc in FIELD_DOCS.items():
        if (cls_name, field) in awaited:
            continue
        info = getattr(models, cls_name).model_fields[field]
        assert info.description == doc.description


def test_every_example_is_valid_for_its_key() -> None:
    """Each example validates against its own property's JSON Schema."""
    schema = spec_json_schema()
    defs = schema["$defs"]
    bad = []
    for owner, key, prop in _schema_properties(schema):
        for example in prop.get("examples", []):
            sub = {"$defs": defs, **{k: v for k, v in prop.items() if k != "examples"}}
            try:
                jsonschema.Draft202012Validator(sub).validate(example)
            except jsonschema.ValidationError as e:
                bad.append(f"{owner}.{key} = {example!r}: {e.message}")
    assert not bad, "\n".join(bad)


def test_field_doc_examples_load_in_a_real_spec() -> None:
    """The top-level examples together form a spec the loader accepts (numerics included)."""
    from geocbf_spec.api import loads_spec

    spec = {
        field: FIELD_DOCS[("Spec", field)].example
        for field in models.Spec.model_fields
        if field not in {"initial", "constraints"}
    }
    spec["constraints"] = FIELD_DOCS[("Spec", "constraints")].example
    spec["initial"] = {
        "q": FIELD_DOCS[("Initial", "q")].example,
        "v": FIELD_DOCS[("Initial", "v")].example,
    }
    loaded = loads_spec(yaml.safe_dump(spec), "examples.yaml")
    assert loaded.system.manifold == "S2"


def test_missing_docs_are_reported_for_a_new_model() -> None:
    """A model added later (e.g. a new constraint shape) is listed until it is described."""

    class HalfspaceProbe(models._Model):
        normal: models.Vector3
        offset: float = 0.0

    try:
        missing = fielddocs.missing_field_docs()
        assert ("HalfspaceProbe", "normal") in missing
        assert ("HalfspaceProbe", "offset") in missing
    finally:
        del HalfspaceProbe
        import gc

        gc.collect()
    assert fielddocs.missing_field_docs() == []


def test_awaited_entries_are_only_the_declared_ones() -> None:
    """Entries written ahead of a model (the shapes of this round) are declared as such."""
    for cls_name, field in fielddocs.awaited_field_docs():
        assert cls_name in fielddocs.AWAITED_MODELS or (cls_name, field) in fielddocs.AWAITED_FIELDS
        assert not hasattr(models, cls_name) or (cls_name, field) in fielddocs.AWAITED_FIELDS


def test_no_landed_model_is_still_awaited() -> None:
    """A model that has landed leaves AWAITED_MODELS (its entries are then checked strictly):
    the shape models of this round (halfspace, ellipsoid, cylinder, pointing, speed) and the
    ``Constraint.shape`` field are in the package."""
    landed = sorted(name for name in fielddocs.AWAITED_MODELS if hasattr(models, name))
    assert not landed, f"remove from fielddocs.AWAITED_MODELS (they have landed): {landed}"
    fields = sorted(
        (c, f)
        for c, f in fielddocs.AWAITED_FIELDS
        if hasattr(models, c) and f in getattr(models, c).model_fields
    )
    assert not fields, f"remove from fielddocs.AWAITED_FIELDS (they have landed): {fields}"


def test_an_awaited_model_that_lands_is_checked_strictly(monkeypatch: pytest.MonkeyPatch) -> None:
    """Entries of an awaited model are skipped until it exists, then checked like all others."""
    awaited = fielddocs.AWAITED_MODELS | {"ProbeShapeConstraint"}
    monkeypatch.setattr(fielddocs, "AWAITED_MODELS", awaited)
    before = fielddocs.awaited_field_docs()
    for field in ("name", "max"):
        doc = fielddocs.FieldDoc(f"{field}.", "-", "x")
        monkeypatch.setitem(FIELD_DOCS, ("ProbeShapeConstraint", field), doc)
    assert fielddocs.unknown_field_docs() == []  # not landed: skipped
    assert ("ProbeShapeConstraint", "max") in fielddocs.awaited_field_docs()

    class ProbeShapeConstraint(models._Model):  # lands, with "max" renamed and no "name"
        maximum: float

    try:
        assert fielddocs.unknown_field_docs() == [
            ("ProbeShapeConstraint", "max"),
            ("ProbeShapeConstraint", "name"),
        ]
        assert ("ProbeShapeConstraint", "maximum") in fielddocs.missing_field_docs()
        assert fielddocs.awaited_field_docs() == before
    finally:
        del ProbeShapeConstraint
        import gc

        gc.collect()


# ----------------------------------------------------------------------- generated reference


def test_spec_reference_lists_every_field_with_its_doc() -> None:
    text = fielddocs.spec_reference_markdown()
    rows = {}
    section = None
    for line in text.splitlines():
        if line.startswith("## "):
            section = line[3:].strip()
        elif line.startswith("| `") and section:
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
            rows[(section, cells[0].strip("`"))] = cells
    for cls in fielddocs.model_classes():
        if cls.__name__ not in spec_json_schema()["$defs"] and cls.__name__ != "Spec":
            continue
        for name, info in cls.model_fields.items():
            key = info.alias or name
            cells = rows.get((cls.__name__, key))
            assert cells is not None, f"{cls.__name__}.{key} missing from the reference"
            doc = FIELD_DOCS[(cls.__name__, name)]
            _key, _type, _default, units, desc, example = cells
            assert desc.replace("\\|", "|") == " ".join(doc.description.split())
            assert units == doc.units
            assert json.loads(example.strip("`")) == doc.example
        for key in cls.allowed_keys():
            assert (cls.__name__, key) in rows, f"{cls.__name__}.{key} missing from the reference"
    assert "**undocumented**" not in text


def test_spec_reference_defaults_match_the_models() -> None:
    text = fielddocs.spec_reference_markdown()
    assert "| `lambda` | number (> 0) | `1000.0` |" in text
    assert '| `fallback` | one of `"zero"`, `"least_violation"` | `"zero"` |' in text
    assert "| `mass` | number (> 0) | required | kg |" in text


def test_hook_renders_every_marker() -> None:
    hooks = _hooks()
    page = f"# x\n\n{hooks.SPEC_MARKER}\n\n{hooks.REPORT_MARKER}\n\n{hooks.CLI_MARKER}\n"
    out = hooks.on_page_markdown(page, page=None, config=None, files=None)
    assert "<!--" not in out
    assert "## CircleReference" in out and "### VerifyReportModel" in out
    assert "## geocbf verify" in out and "--samples SAMPLES" in out
    # every report field with a description
    from geocbf_spec.verify.report_model import VerifyReportModel

    for name, info in VerifyReportModel.model_fields.items():
        assert f"| `{name}` |" in out and info.description, name


def test_report_reference_covers_every_block() -> None:
    hooks = _hooks()
    text = hooks.verify_report_markdown()
    from geocbf_spec.verify import report_model

    blocks = [
        obj.__name__
        for obj in vars(report_model).values()
        if isinstance(obj, type)
        and issubclass(obj, report_model._Block)
        and obj is not report_model._Block
    ]
    for name in blocks:
        assert f"### {name}" in text, name


# ------------------------------------------------------------------------------ the site


def _nav_files(nav: Any) -> list[str]:
    if isinstance(nav, str):
        return [nav]
    if isinstance(nav, list):
        return [f for item in nav for f in _nav_files(item)]
    if isinstance(nav, dict):
        return [f for v in nav.values() for f in _nav_files(v)]
    return []


def _mkdocs_config() -> dict[str, Any]:
    return yaml.safe_load((ROOT / "mkdocs.yml").read_text())


def test_every_page_is_in_the_nav_and_exists() -> None:
    nav = _nav_files(_mkdocs_config()["nav"])
    pages = sorted(str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md"))
    assert sorted(nav) == pages


def test_relative_links_resolve() -> None:
    """Links between pages (and to headings) point to files and anchors that exist."""
    link = re.compile(r"\]\(([^)\s]+)\)")
    broken = []
    for page in DOCS.rglob("*.md"):
        text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
        for target in link.findall(text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve()
            if not dest.is_file():
                broken.append(f"{page.relative_to(DOCS)}: {target}")
            elif anchor and dest.suffix == ".md":
                heads = [
                    re.sub(r"[^\w\- ]", "", h.lower()).strip().replace(" ", "-")
                    for h in re.findall(r"^#+ (.+)$", dest.read_text(), flags=re.M)
                ]
                if anchor not in heads:
                    broken.append(f"{page.relative_to(DOCS)}: {target} (no such heading)")
    assert not broken, broken


def test_site_needs_no_network() -> None:
    """No remote fonts, scripts or stylesheets: the site builds and renders offline."""
    cfg = _mkdocs_config()
    assert cfg["theme"]["font"] is False
    assert cfg.get("strict") is True
    for key in ("extra_javascript", "extra_css"):
        assert not [x for x in cfg.get(key, []) if "://" in str(x)]
    plugins = {next(iter(p)) if isinstance(p, dict) else p for p in cfg["plugins"]}
    assert plugins <= {"search", "mkdocstrings"}


def test_tutorial_per_example_spec() -> None:
    """Every spec in specs/ has a tutorial that runs it."""
    for spec in sorted((ROOT / "specs").glob("*.yaml")):
        hits = [
            p for p in (DOCS / "tutorials").glob("*.md") if f"specs/{spec.name}" in p.read_text()
        ]
        assert hits, f"no tutorial uses specs/{spec.name}"


def _quoted_outputs(command: str) -> list[tuple[str, str, str]]:
    """``(page, argument, quoted output)`` of every ``$ geocbf COMMAND ARG`` in a text block of
    the tutorials: the lines after it up to the block's end or the next ``$`` line."""
    out = []
    for page in sorted((DOCS / "tutorials").glob("*.md")):
        for block in re.findall(r"```text\n(.*?)```", page.read_text(), flags=re.S):
            for m in re.finditer(rf"^\$ geocbf {command} (\S+)\n((?:(?!\$ ).*\n)*)", block, re.M):
                out.append((page.name, m.group(1), m.group(2).strip("\n").strip()))
    return out


def test_quoted_check_output_is_what_check_prints(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every ``geocbf check SPEC`` quoted in a tutorial is, line for line, what the current
    code prints (the constraint table, the shape lines and any warning). The CLI's ``main``
    runs in this process (what ``geocbf`` runs; a process per quote only re-imported it)."""
    from geocbf_spec.cli import main

    quoted = _quoted_outputs("check")
    assert {arg for _p, arg, _o in quoted} >= {
        f"specs/{p.name}" for p in (ROOT / "specs").glob("*.yaml")
    }
    monkeypatch.chdir(ROOT)  # the quoted paths are relative to the repository
    for page, arg, text in quoted:
        capsys.readouterr()
        code = main(["check", arg])
        out, err = capsys.readouterr()
        assert code == 0, err
        assert text == out.strip(), f"{page}: the quoted `geocbf check {arg}` is stale"


def test_strict_build_or_generator() -> None:
    """With mkdocs installed: the strict build. Without it: the pages the hook generates."""
    if importlib.util.find_spec("mkdocs") is None:
        hooks = _hooks()
        for page in DOCS.rglob("*.md"):
            out = hooks.render(page.read_text())
            assert "<!-- geocbf:" not in out, page
        spec_page = hooks.render((DOCS / "reference" / "spec.md").read_text())
        assert spec_page.count("\n## ") >= 20
        return
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        r = subprocess.run(
            [sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", tmp],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        assert r.returncode == 0, r.stderr[-3000:]
        html = (Path(tmp) / "reference" / "spec.html").read_text()
        assert FIELD_DOCS[("S2System", "length")].description in html


@pytest.mark.parametrize("bad", ["not-a-marker", ""])
def test_render_leaves_pages_without_markers(bad: str) -> None:
    assert _hooks().render(f"# t\n{bad}\n") == f"# t\n{bad}\n"
