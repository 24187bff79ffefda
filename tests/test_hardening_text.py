"""Issue 11: user text (spec names, constraint names, file names) is data, never code or markup.

* ``geocbf testgen`` embeds every spec-derived string as an ASCII Python literal: the generated
  module is the same code for every spec, and running it executes nothing from the spec.
* Figures draw names literally (no mathtext, no TeX), bounded in length; PNGs follow the umask.
* Names are bounded in the spec model; terminal output escapes control characters.
"""

from __future__ import annotations

import ast
import io
import json
import os
import re
import shlex
import subprocess
import sys
import tokenize
from pathlib import Path

import matplotlib
import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

matplotlib.use("Agg")

from geocbf_spec import load_spec, loads_spec
from geocbf_spec.api import simulate_spec
from geocbf_spec.cli import main
from geocbf_spec.errors import SpecError
from geocbf_spec.plots import (
    MAX_FIGURE_TEXT,
    MAX_LEGEND_ROWS,
    literal,
    plot_motion_3d,
    plot_timeseries,
)
from geocbf_spec.spec.models import MAX_NAME_LENGTH
from geocbf_spec.testing.harness import Case, SpecHarness
from geocbf_spec.testing.testgen import MAX_IDENT_LENGTH, _literal, default_output, write_module
from geocbf_spec.textsafe import MAX_SHOWN_TEXT, for_terminal

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "specs" / "paper_fig2_point_mass.yaml"
PWNED_NAME = '""";__import__("os").system("touch pwned");"""'
PWNED_FILE = 'a"+str(__import__("os").system("touch pwned"))+".yaml'

HOSTILE_NAMES = [
    PWNED_NAME,
    "'''; import os; os.system('touch pwned'); '''",
    'trailing quote"',
    "trailing backslash\\",
    "back\\slash \\' \\\" \\\\",
    "\\N{BULLET} and \\N{not a name} and \\x4",
    "line\nbreak\r\nand\ttab",
    "nul\x00byte",
    "close ) ] } brackets",
    "# a comment\nimport os",
    '{SPEC} {0} %s f"{__import__("os")}"',
    "bidi \u202eevil\u2066 \u2028 zero\u200bwidth",
    "ünïcödé ✓ 漢字 🙂",
    "esc \x1b[31mred\x1b[0m \x7f \x85 \x9b",
]


def _spec_data(name: str = "benign", constraint_names=("inner", "outer"), t_final=0.2) -> dict:
    d = yaml.safe_load(BASE.read_text())
    d["name"] = name
    for c, n in zip(d["constraints"], constraint_names, strict=True):
        c["name"] = n
    d["simulation"]["t_final"] = t_final
    return d


def _write_spec(path: Path, **kw) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    # ASCII-only YAML: every hostile character is a YAML escape, which the loader accepts
    path.write_text(yaml.safe_dump(_spec_data(**kw), allow_unicode=False), encoding="utf-8")
    return path


def _env() -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    env.pop("PYTHONIOENCODING", None)
    return env


# ------------------------------------------------------------------------------------- testgen
def _skeleton(src: str) -> str:
    """The module's AST with every string constant blanked (the code, whatever the text)."""
    tree = ast.parse(src)
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            node.value = ""
    return ast.dump(tree)


def _comments(src: str) -> list[str]:
    toks = tokenize.generate_tokens(io.StringIO(src).readline)
    return [t.string for t in toks if t.type == tokenize.COMMENT]


def _constants(src: str) -> dict[str, str]:
    """Module-level ``NAME = "literal"`` assignments."""
    out = {}
    for node in ast.parse(src).body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant):
            out[node.targets[0].id] = node.value.value
    return out


def _strings(src: str) -> list[str]:
    return [
        n.value
        for n in ast.walk(ast.parse(src))
        if isinstance(n, ast.Constant) and isinstance(n.value, str)
    ]


@pytest.fixture
def benign_module(tmp_path):
    spec = _write_spec(tmp_path / "specs" / "benign.yaml")
    out = write_module(spec, tmp_path / "tests" / "test_benign.py", properties=["row_consistency"])
    return out.read_text()


def _assert_only_literals(src: str, benign: str, name: str, spec_path: Path, out: Path) -> None:
    assert src.isascii()  # every non-ASCII character is an escape: no invisible characters
    compile(src, "<generated>", "exec")
    assert _skeleton(src) == _skeleton(benign)  # the same code as for a benign spec
    assert _comments(src) == _comments(benign)
    assert ast.get_docstring(ast.parse(src)) == ast.get_docstring(ast.parse(benign))
    consts = _constants(src)
    assert consts["SPEC_NAME"] == name
    assert (out.resolve().parent / consts["SPEC_FILE"]).resolve() == spec_path.resolve()
    # the only string constants that differ from the benign module's are those two
    differ = [a for a, b in zip(_strings(src), _strings(benign), strict=True) if a != b]
    assert set(differ) <= {consts["SPEC_NAME"], consts["SPEC_FILE"]}


@given(st.text(alphabet=st.characters(exclude_categories=())))  # surrogates too
@settings(max_examples=300, deadline=None)
def test_literal_is_an_exact_ascii_python_literal(text):
    lit = _literal(text)
    assert lit.isascii() and lit.isprintable()
    assert ast.literal_eval(lit) == text
    tree = ast.parse(f"X = {lit}")
    assert isinstance(tree.body[0].value, ast.Constant)  # one literal, nothing else


@pytest.mark.parametrize("name", HOSTILE_NAMES, ids=range(len(HOSTILE_NAMES)))
def test_testgen_embeds_hostile_names_as_literals(tmp_path, benign_module, name):
    spec = _write_spec(tmp_path / "specs" / "benign.yaml", name=name, constraint_names=(name, "x"))
    assert load_spec(spec).name == name  # the loader accepts it: the test is meaningful
    out = write_module(spec, tmp_path / "tests" / "test_h.py", properties=["row_consistency"])
    _assert_only_literals(out.read_text(), benign_module, name, spec, out)


HOSTILE_FILES = [
    PWNED_FILE,
    "x'''y.yaml",
    'x"""y.yaml',
    "b\\s\\.yaml",
    "new\nline.yaml",
    "$(touch pwned)`touch pwned`.yaml",
    "\\N{BULLET}.yaml",
    "# hash ) ] }.yaml",
    "ünï€.yaml",
    os.fsdecode(b"\xff\xfebad-utf8.yaml"),  # not UTF-8: a surrogate-escaped str
]


@pytest.mark.parametrize("fname", HOSTILE_FILES, ids=range(len(HOSTILE_FILES)))
def test_testgen_embeds_hostile_spec_paths_as_literals(tmp_path, benign_module, fname):
    spec = _write_spec(tmp_path / "specs" / fname)
    out = write_module(spec, tmp_path / "tests" / "test_h.py", properties=["row_consistency"])
    _assert_only_literals(out.read_text(), benign_module, "benign", spec, out)
    # the default output name is a plain ASCII module name in tests/
    d = default_output(spec)
    assert d.parent == Path("tests")
    assert re.fullmatch(rf"test_[a-z0-9_]{{1,{MAX_IDENT_LENGTH}}}\.py", d.name), d


def test_generated_modules_run_without_executing_spec_text(tmp_path):
    """Before the fix both modules ran ``touch pwned`` when pytest imported them."""
    s1 = _write_spec(tmp_path / "specs" / "named.yaml", name=PWNED_NAME)
    s2 = _write_spec(tmp_path / "specs" / PWNED_FILE)
    for spec, out in ((s1, "test_g1.py"), (s2, "test_g2.py")):
        rc = main(["testgen", str(spec), "-o", str(tmp_path / "tests" / out)])
        assert rc == 0
        assert not (tmp_path / "pwned").exists()
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--rootdir", ".",
         "-k", "row_consistency", "tests/test_g1.py", "tests/test_g2.py"],
        cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 passed" in r.stdout
    assert not (tmp_path / "pwned").exists() and not (ROOT / "pwned").exists()
    assert not (tmp_path / "tests" / "pwned").exists()


@pytest.mark.parametrize(
    "stem",
    ["../../etc/passwd", "a/b\\c", "..", ".", "", "x" * 1000, "ünï", "CON", "-rf", "a b.c"],
)
def test_default_output_name_is_sanitised(stem):
    d = default_output(Path("specs") / f"{stem}.yaml")
    assert d.parent == Path("tests") and "/" not in d.name and ".." not in d.name
    assert re.fullmatch(rf"test_[a-z0-9_]{{1,{MAX_IDENT_LENGTH}}}\.py", d.name), d


def test_property_failure_replay_command_is_shell_safe(tmp_path):
    src = str(tmp_path / "$(touch pwned) `touch pwned` \"'; rm -rf x.yaml")
    h = SpecHarness(load_spec(BASE), source=src)
    case = Case(0.0, np.array([2.0, 0.0, 0.0]), np.zeros(3))
    msg = str(h.fail("row_consistency", case, "because"))
    cmd = next(line for line in msg.splitlines() if line.startswith("  replay: "))
    argv = shlex.split(cmd.removeprefix("  replay: "))
    assert argv[:2] == ["python", "-c"] and len(argv) == 3
    assert repr(src) in argv[2]  # the shell hands python the call unchanged: nothing expands


# ----------------------------------------------------------------------------- figures (item 2)
MATH_TEXTS = [r"$\foo$", "$x^$", "$", "a$b", r"\$", "$$", r"$\frac{$", "_hidden", "{}%#&~^\\"]


@pytest.mark.parametrize("text", MATH_TEXTS)
def test_literal_is_drawn_as_written(text):
    import matplotlib.pyplot as plt
    from matplotlib.text import Text

    t = Text(0, 0, literal(text))
    shown, math = t._preprocess_math(t.get_text())
    assert (shown, math) == (for_terminal(text, MAX_FIGURE_TEXT), False)
    fig, ax = plt.subplots()
    ax.set_title(literal(text))
    ax.plot([0, 1], label=f"run: {literal(text)}")
    ax.legend()
    fig.canvas.draw()  # raised ValueError (mathtext) for "$\foo$" before
    plt.close(fig)


def test_literal_bounds_and_escapes():
    assert len(literal("x" * 100_000)) < MAX_FIGURE_TEXT + 40
    assert "\n" not in literal("a\nb") and "\x1b" not in literal("\x1b[31m")


def test_simulate_and_sweep_with_mathtext_names(tmp_path, capsys):
    spec = _write_spec(
        tmp_path / "m.yaml", name=r"$\foo$ a$b", constraint_names=(r"$\bar$", "$x^$"), t_final=0.1
    )
    out = tmp_path / "run"
    argv = ["simulate", str(spec), "--out", str(out), "--quiet"]
    assert main([*argv, "--controller", "clf_cbf_qp,geometric_pd"]) == 0  # exit 4 before
    for p in ("timeseries.png", "motion3d.png", "clf_cbf_qp/timeseries.png"):
        assert (out / p).stat().st_size > 1000
    sweep = tmp_path / "sweep"
    grid = ["--sweep", r"name=$\foo$,$x^$", "--sweep", r"constraints[0].name=$\bar$,b"]
    rc = main(["verify", str(spec), "--samples", "100", "--quiet", "--out", str(sweep), *grid])
    assert rc in (0, 1, 3)
    assert (sweep / "sweep.png").stat().st_size > 1000
    capsys.readouterr()


def test_figures_ignore_usetex_in_the_users_matplotlibrc(tmp_path):
    spec = loads_spec(yaml.safe_dump(_spec_data(name="100% {#} & ~ $x$_", t_final=0.05)))
    r = simulate_spec(spec)
    with matplotlib.rc_context({"text.usetex": True}):  # would need LaTeX, and break on "%#&"
        plot_timeseries([r], tmp_path / "t.png")
        plot_motion_3d([r], tmp_path / "m.png", spec)
    assert (tmp_path / "m.png").stat().st_size > 1000


def test_names_in_other_scripts_give_no_glyph_warnings(tmp_path, recwarn):
    spec = loads_spec(yaml.safe_dump(_spec_data(name="漢字 🙂", constraint_names=("💩", "ß"))))
    r = simulate_spec(spec, t_final=0.02)
    plot_timeseries([r], tmp_path / "t.png")
    plot_motion_3d([r], tmp_path / "m.png", spec)
    assert not [w for w in recwarn if "Glyph" in str(w.message)]  # 8 lines on stderr before


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[16:24]
    return int.from_bytes(head[:4], "big"), int.from_bytes(head[4:], "big")


def test_timeseries_legend_is_bounded_with_many_constraints(tmp_path):
    """600 constraints gave a 1685 x 10548 px figure and 25 s of layout: the legend is capped."""
    sizes = []
    for n in (MAX_LEGEND_ROWS + 1, 40):
        d = _spec_data(t_final=0.01)
        c0 = d["constraints"][0]
        d["constraints"] = [
            {**c0, "name": f"obstacle-{i:03d}", "center": [-2.0 - 0.01 * i, 3.0, 3.0],
             "radius": 0.1}
            for i in range(n)
        ]  # fmt: skip
        spec = loads_spec(yaml.safe_dump(d))
        plot_timeseries([simulate_spec(spec)], tmp_path / f"t{n}.png")
        sizes.append(_png_size(tmp_path / f"t{n}.png"))
    assert sizes[0] == sizes[1]


# ------------------------------------------------------------------------------ names (item 3)
@pytest.mark.parametrize("where", ["name", "constraint"])
def test_long_names_are_refused_by_the_spec_model(where, tmp_path, capsys):
    long = "y" * 20_000
    kw = {"name": long} if where == "name" else {"constraint_names": (long, "b")}
    with pytest.raises(SpecError) as e:
        loads_spec(yaml.safe_dump(_spec_data(**kw)))
    assert f"at most {MAX_NAME_LENGTH} characters" in e.value.message
    assert e.value.path == ("name" if where == "name" else "constraints[0].name")
    assert len(e.value.message) < 300
    spec = tmp_path / "long.yaml"
    spec.write_text(yaml.safe_dump(_spec_data(**kw)))
    assert main(["simulate", str(spec), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and len(err) < 400
    # exactly the limit is accepted
    ok = "z" * MAX_NAME_LENGTH
    assert loads_spec(yaml.safe_dump(_spec_data(name=ok, constraint_names=(ok, "b")))).name == ok


def test_lone_surrogate_name_is_refused():
    text = yaml.safe_dump(_spec_data()).replace("name: benign", 'name: "a\\uD800b"')
    with pytest.raises(SpecError, match="lone surrogate"):
        loads_spec(text)


# -------------------------------------------------------------------------- file modes (item 4)
@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_every_output_follows_the_umask(tmp_path, umask):
    """simulate (PNGs were 0600), verify --out (shards were 0600), a sweep and testgen."""
    spec = _write_spec(tmp_path / "s.yaml", t_final=0.05)
    out = tmp_path / "out"
    runs = [
        ["simulate", str(spec), "--out", str(out / "sim"), "--quiet",
         "--controller", "clf_cbf_qp,geometric_pd"],
        ["verify", str(spec), "--out", str(out / "ver"), "--samples", "100", "--quiet",
         "--json", str(out / "report.json")],
        ["verify", str(spec), "--out", str(out / "sweep"), "--samples", "100", "--quiet",
         "--sweep", "gamma=1,2"],
        ["testgen", str(spec), "-o", str(out / "tests" / "test_s.py")],
    ]  # fmt: skip
    # one process under the umask runs the four commands (the CLI's main, as `geocbf` does):
    # the umask is read when geocbf_spec is imported, so it has to be a fresh process, but
    # not one per command (each would import numpy, numba and matplotlib again)
    driver = (
        "import json, sys\nfrom geocbf_spec.cli import main\n"
        "print(json.dumps([main(argv) for argv in json.loads(sys.argv[1])]))"
    )
    r = subprocess.run(
        [sys.executable, "-c", driver, json.dumps(runs)], env=_env(), cwd=ROOT,
        capture_output=True, text=True, timeout=600, preexec_fn=lambda: os.umask(umask),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    codes = json.loads(r.stdout.splitlines()[-1])
    assert len(codes) == len(runs) and all(c in (0, 1, 3) for c in codes), (codes, r.stderr)
    files = [p for p in out.rglob("*") if p.is_file()]
    assert {p.suffix for p in files} >= {".png", ".json", ".npz", ".csv", ".py"}
    assert any(p.parent.name == "shards" for p in files)
    for p in files:
        assert oct(p.stat().st_mode & 0o777) == oct(0o666 & ~umask), p


# ---------------------------------------------------------------------- terminal text (item 5)
@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("plain text ünï 漢字", "plain text ünï 漢字"),
        ("a\x1b[31mb", "a\\x1b[31mb"),
        ("l1\nl2\r\x00\x7f\x85\u009b", "l1\\nl2\\r\\x00\\x7f\\x85\\x9b"),
        ("\u202eabc\u2028", "\\u202eabc\\u2028"),
        ("\ud800", "\\ud800"),
        ("tab\there", "tab\\there"),
    ],
)
def test_for_terminal_escapes_control_characters(text, want):
    assert for_terminal(text) == want
    assert for_terminal(text).isprintable()


def test_for_terminal_bounds_length_and_keeps_chosen_newlines():
    s = for_terminal("x" * (MAX_SHOWN_TEXT + 5))
    assert s.endswith("... (5 more characters)") and len(s) < MAX_SHOWN_TEXT + 30
    assert for_terminal("a\nb\x1bc", keep_newlines=True) == "a\nb\\x1bc"
    assert for_terminal("x" * 10, None) == "x" * 10


NASTY = "red\x1b[31mRED\nforged line\r\x1b[2Jcleared"


def _assert_clean(text: str) -> None:
    assert "\x1b" not in text and "\r" not in text and "\x00" not in text
    assert not any(line.startswith(("forged", "cleared")) for line in text.splitlines())


def test_check_simulate_verify_print_names_escaped(tmp_path, capsys):
    spec = _write_spec(tmp_path / "n.yaml", name=NASTY, constraint_names=(NASTY + "!", "x\n\x00"))
    assert main(["check", str(spec)]) == 0
    out = capsys.readouterr().out
    _assert_clean(out)
    assert "red\\x1b[31mRED\\nforged line" in out
    assert main(["simulate", str(spec), "--out", str(tmp_path / "o"), "--quiet", "--no-plots"]) == 0
    _assert_clean(capsys.readouterr().out)
    assert main(["verify", str(spec), "--samples", "100", "--quiet"]) in (0, 1, 3)
    out = capsys.readouterr().out
    _assert_clean(out)
    assert "red\\x1b[31mRED" in out


def test_verify_replay_prints_the_path_escaped(tmp_path, capsys):
    spec = _write_spec(tmp_path / "r\x1b[31m\nforged line.yaml", constraint_names=(NASTY, "b"))
    state = '{"q": [2, 0, 0], "v": [0, 0, 0], "t": 0}'
    assert main(["verify", str(spec), "--replay", state]) in (0, 1)
    out = capsys.readouterr().out
    _assert_clean(out)
    assert out.count("\n") == 1


def test_error_messages_are_escaped_once(tmp_path, capsys):
    bad = tmp_path / "no\x1b[2Jsuch\nforged line.yaml"
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    _assert_clean(err)
    assert err.startswith("error: ") and err.count("\n") == 1
    # the loader's list of problems keeps one line per problem, and only those
    d = _spec_data(name="n\x1b[2J\nforged line")
    d["clf"]["alpha"] = "four"
    d["qp"]["lambda"] = -1.0
    spec = tmp_path / "two\x1b[2J\nforged line.yaml"
    spec.write_text(yaml.safe_dump(d))
    assert main(["check", str(spec)]) == 2
    err = capsys.readouterr().err
    _assert_clean(err)
    lines = err.splitlines()
    assert "2 problems" in lines[0] and len(lines) == 3
    assert all(line.startswith("  ") for line in lines[1:])


def test_testgen_prints_paths_escaped(tmp_path, capsys):
    spec = _write_spec(tmp_path / "s\x1b[31m.yaml")
    assert main(["testgen", str(spec), "-o", str(tmp_path / "t\x1b[2J\nforged line.py")]) == 0
    _assert_clean(capsys.readouterr().out)


def test_output_on_an_ascii_terminal_does_not_crash(tmp_path):
    spec = _write_spec(tmp_path / "u.yaml", name="ünïcödé ✓", constraint_names=("漢字", "b"))
    r = subprocess.run(
        [sys.executable, "-m", "geocbf_spec.cli", "check", str(spec)],
        env={**_env(), "PYTHONIOENCODING": "ascii"}, cwd=ROOT, capture_output=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr  # UnicodeEncodeError, exit 4, before
    out = r.stdout.decode("ascii")
    assert "\\xfcn\\xefc\\xf6d\\xe9" in out and "\\u6f22" in out


def test_sweep_csv_cells_are_not_formulas(tmp_path, capsys):
    """A swept name that a spreadsheet would run (``=HYPERLINK(...)``) is written with ``'``;
    numbers (negative ones too) stay numbers."""
    import csv

    from geocbf_spec.cli import main

    spec = Path(__file__).resolve().parent.parent / "specs" / "paper_fig2_point_mass.yaml"
    out = tmp_path / "sweep"
    code = main(
        [
            "verify", str(spec), "--samples", "200", "--quiet", "--out", str(out),
            "--sweep", 'name==HYPERLINK("http://x"),+SUM(1),-2+3,plain',
        ]
    )  # fmt: skip
    capsys.readouterr()
    assert code in (0, 1, 3)
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    names = [r["name"] for r in rows]
    assert names == ['\'=HYPERLINK("http://x")', "'+SUM(1)", "'-2+3", "plain"]
    assert all(not v.startswith(("=", "+", "@")) for r in rows for v in r.values())
    assert all(float(r["variant"]) >= 0 for r in rows)
