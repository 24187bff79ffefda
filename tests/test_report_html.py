"""DIR/index.html of simulate and verify runs: self-contained, every user string escaped (hostile
spec names, constraint names and paths), every plot and the animation embedded, the verdicts and
the counterexamples with their replay commands, the input text."""

from __future__ import annotations

import base64
import json
import shlex
from html.parser import HTMLParser
from pathlib import Path
from typing import Any, ClassVar

import pytest

from geocbf_spec import report_html
from geocbf_spec.cli import main

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs"
HOSTILE = "</pre><script>alert(1)</script>"
ALLOWED_TAGS = {
    "html", "head", "meta", "title", "style", "body", "main", "h1", "h2", "h3", "div", "code",
    "table", "thead", "tbody", "tr", "th", "td", "span", "p", "figure", "img", "video",
    "figcaption", "pre", "ul", "li",
}  # fmt: skip
ALLOWED_ATTRS = {
    "lang", "charset", "http-equiv", "content", "name", "class", "src", "alt", "controls",
    "muted", "loop", "autoplay", "playsinline",
}  # fmt: skip


class _Page(HTMLParser):
    """Every start tag with its attributes, and the text (entities decoded)."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.data: list[str] = []
        self.pre: list[str] = []
        self._in_pre = False

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        self._in_pre = self._in_pre or tag == "pre"

    def handle_endtag(self, tag):
        if tag == "pre":
            self._in_pre = False

    def handle_data(self, data):
        self.data.append(data)
        if self._in_pre:
            self.pre.append(data)


def parse(path: Path) -> _Page:
    p = _Page()
    p.feed(path.read_text(encoding="utf-8"))
    p.close()
    return p


def assert_inert_and_self_contained(page: _Page) -> None:
    """No tag outside the page's own vocabulary (no script, iframe, link, object, a, form), no
    event-handler attribute, every src a data: URI, and nothing that loads a remote resource."""
    for tag, attrs in page.tags:
        assert tag in ALLOWED_TAGS, tag
        for name, value in attrs.items():
            assert not name.startswith("on"), (tag, name)
            assert name in ALLOWED_ATTRS, name
            if name == "src":
                assert value is not None and value.startswith(("data:image/", "data:video/"))
    csp = [a["content"] for t, a in page.tags if a.get("http-equiv") == "Content-Security-Policy"]
    assert csp and "default-src 'none'" in csp[0] and "script-src" not in csp[0]


def _hostile_spec(folder: Path) -> Path:
    text = (SPECS / "paper_fig3_spherical_pendulum.yaml").read_text()
    text = text.replace("name: paper-fig3-spherical-pendulum", f'name: "{HOSTILE}&amp;\\u202e"')
    text = text.replace("name: inner_cone", 'name: "<img src=x onerror=alert(2)>"')
    d = folder / HOSTILE.replace("/", "_")
    d.mkdir(parents=True)
    p = d / "spec <b>.yaml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def simulate_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("sim")
    spec = _hostile_spec(base)
    out = base / "out"
    argv = ["simulate", str(spec), "--out", str(out), "--t-final", "0.2", "--quiet"]
    rc = main([*argv, "--controller", "clf_cbf_qp,geometric_pd", "--animate"])
    assert rc == 0
    return spec, out


def test_simulate_page_escapes_every_user_string(simulate_run):
    spec, out = simulate_run
    raw = (out / "index.html").read_text()
    assert "<script" not in raw and "<img src=x" not in raw and "<b>" not in raw
    page = parse(out / "index.html")
    assert_inert_and_self_contained(page)
    text = "".join(page.data)
    assert HOSTILE in text  # shown literally, as text
    assert "<img src=x onerror=alert(2)>" in text  # the constraint name, as text
    assert "&amp;\\u202e" in text  # entity text kept as typed; the bidi override made visible
    assert str(spec) in text or str(spec).replace("\u202e", "\\u202e") in text


def test_simulate_page_embeds_every_plot_and_the_animation(simulate_run):
    _spec, out = simulate_run
    page = parse(out / "index.html")
    srcs = [a["src"] for t, a in page.tags if t == "img"]
    pngs = sorted(p.relative_to(out).as_posix() for p in out.rglob("*.png"))
    assert len(pngs) == 6  # the comparison and each controller's timeseries and motion3d
    embedded = {base64.b64decode(s.split(",", 1)[1]) for s in srcs}
    for name in pngs:
        assert (out / name).read_bytes() in embedded, name
    (anim,) = out.glob("animation.*")  # a GIF, or an MP4 where ffmpeg is installed
    videos = [a["src"] for t, a in page.tags if t == "video"]
    embedded |= {base64.b64decode(s.split(",", 1)[1]) for s in videos}
    assert anim.read_bytes() in embedded
    assert [s[:15] for s in srcs].count("data:image/gif;") + len(videos) == 1
    # the summary table: one row per controller, their safe verdicts, the status counts
    text = "".join(page.data)
    for k in ("clf_cbf_qp", "geometric_pd"):
        s = json.loads((out / k / "summary.json").read_text())
        assert k in text and f"optimal {s['status_counts']['optimal']}" in text
    assert "max |u_j| (inf-norm)" in text


def test_simulate_page_shows_the_spec_text(simulate_run):
    spec, out = simulate_run
    page = parse(out / "index.html")
    pre = "".join(page.pre)
    body = spec.read_text()
    # control characters are made visible (none in this file but the newlines, kept)
    assert body.strip() in pre


def test_manifest_lists_the_page(simulate_run):
    _spec, out = simulate_run
    files = json.loads((out / "geocbf-run.json").read_text())["files"]
    (anim,) = out.glob("animation.*")
    assert {"index.html", anim.name} <= set(files)


def test_no_plots_page_says_so(tmp_path):
    out = tmp_path / "o"
    spec = str(SPECS / "paper_fig2_point_mass.yaml")
    assert main(["simulate", spec, "--out", str(out), "--t-final", "0.05", "--quiet",
                 "--no-plots"]) == 0  # fmt: skip
    page = parse(out / "index.html")
    assert_inert_and_self_contained(page)
    assert not [t for t, _a in page.tags if t == "img"]
    assert "no plots (--no-plots)" in "".join(page.data)


def test_verify_page_of_a_failing_campaign(tmp_path, capsys):
    camp = ROOT / "verify" / "fault_unequal_gamma_spheres.yaml"
    out = tmp_path / "v"
    rc = main(["verify", str(camp), "--samples", "2000", "--out", str(out), "--quiet"])
    printed = capsys.readouterr().out
    assert rc == 0  # the campaign matches its expectation (fail)
    page = parse(out / "index.html")
    assert_inert_and_self_contained(page)
    text = "".join(page.data)
    report = json.loads((out / "report.json").read_text())
    assert report["verdict"] == "fail"
    badges = [a for t, a in page.tags if t == "span" and "badge" in (a.get("class") or "")]
    assert "badge fail" in [b["class"] for b in badges]
    # every listed counterexample's replay command is the one the terminal printed
    replays = [ln.strip()[len("replay: ") :] for ln in printed.splitlines() if "replay:" in ln]
    assert replays
    for cmd in replays:
        assert cmd in text
    assert f"geocbf verify {shlex.quote(str(camp))} --replay" in text
    ces = report["feasibility"]["counterexamples"] + report["singular_set"]["counterexamples"]
    assert f"Counterexamples ({len(ces)})" in text
    # the campaign and its spec, as text
    assert camp.read_text().strip() in "".join(page.pre)
    assert (SPECS / "paper_fig2_point_mass.yaml").read_text().strip() in "".join(page.pre)
    assert "fault-unequal-gamma-spheres" in text and "matches" in text


def test_verify_page_escapes_a_hostile_report():
    class Rep:
        def __init__(self):
            self.data = json.loads(
                (ROOT / "tests/data/verify_golden/paper_fig2_point_mass.json").read_text()
            )
            self.data["spec"]["name"] = HOSTILE
            self.data["checks"]["feasibility"]["summary"] = HOSTILE

        counterexamples: ClassVar[list[dict[str, Any]]] = [
            {"margin": -1.0, "where": HOSTILE, "q": [0, 0, 0], "v": [0, 0, 0], "t": 0.0,
             "binding_rows": [HOSTILE], "qp_status": "<b>x</b>", "distance_to_D": None}
        ]  # fmt: skip

        def text(self, replay=None):
            return HOSTILE + "\n" + str(replay)

    body = report_html.verify_page(Rep(), [(HOSTILE, HOSTILE)], f"geocbf verify '{HOSTILE}'")
    html_text = report_html.page(HOSTILE, body)
    assert "<script" not in html_text and "<b>" not in html_text
    p = _Page()
    p.feed(html_text)
    assert_inert_and_self_contained(p)
    assert "".join(p.data).count(HOSTILE) >= 7


def test_sweep_page(tmp_path, capsys):
    spec = str(SPECS / "paper_fig2_point_mass.yaml")
    out = tmp_path / "s"
    rc = main(["verify", spec, "--sweep", "gamma=1,2", "--samples", "200", "--out", str(out),
               "--quiet"])  # fmt: skip
    capsys.readouterr()
    assert rc in (0, 1, 3)
    page = parse(out / "index.html")
    assert_inert_and_self_contained(page)
    text = "".join(page.data)
    assert "2 variants of gamma" in text and "variant 0" in text and "variant 1" in text
    srcs = [a["src"] for t, a in page.tags if t == "img"]
    assert (
        len(srcs) == 1
        and base64.b64decode(srcs[0].split(",", 1)[1]) == (out / "sweep.png").read_bytes()
    )


def test_embed_mp4_and_large_files(tmp_path, monkeypatch):
    mp4 = tmp_path / "animation.mp4"
    mp4.write_bytes(b"\x00\x00\x00\x18ftypmp42")
    out = report_html.embed(mp4, "the motion <i>")
    assert out.startswith("<figure><video controls muted loop autoplay playsinline ")
    assert 'src="data:video/mp4;base64,' in out and "<i>" not in out
    monkeypatch.setattr(report_html, "MAX_EMBED_BYTES", 4)
    assert "too large to embed" in report_html.embed(mp4, "x")
    assert "could not be read" in report_html.embed(tmp_path / "missing.png", "x")
