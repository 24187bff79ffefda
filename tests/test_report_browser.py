"""index.html in a real headless browser (Chromium, driven by Playwright).

A simulate run (two controllers, plots, the animation) and a verify run (a failing campaign, its
counterexamples) write their pages; Chromium opens each from ``file://`` with networking off and
the test asserts: no console error and no page error, no failed request, every ``<img>`` decoded
(``naturalWidth > 0``), the animation element loaded, no script on the page; then it takes a
full-page screenshot (a non-empty PNG) into the test's tmp folder.

Chromium comes from the system packages (``.ci/run`` installs Debian's ``chromium``); Playwright
from the dev extra, launched on that executable (no ``playwright install``: nothing downloaded).
Under CI (``CI=true``) a missing browser or driver fails the test; elsewhere it is skipped with
the reason.
"""

from __future__ import annotations

import os
import shutil
import struct
from pathlib import Path

import pytest

from geocbf_spec.cli import main

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
]


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None and os.path.exists("/usr/bin/chromium"):
        exe = "/usr/bin/chromium"
    if exe is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI=true but chromium is not installed (.ci/run installs it with apt-get)")
        pytest.skip("chromium is not installed (apt-get install chromium): no browser to test in")
    return exe


@pytest.fixture(scope="module")
def browser():
    exe = _chromium()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        if os.environ.get("CI") == "true":
            pytest.fail("CI=true but playwright is not installed (it is in the dev extra)")
        pytest.skip("playwright is not installed: pip install -e '.[dev]'")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    base = tmp_path_factory.mktemp("pages")
    sim = base / "sim"
    spec = ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"
    argv = ["simulate", str(spec), "--out", str(sim), "--t-final", "0.25", "--quiet"]
    assert main([*argv, "--controller", "clf_cbf_qp,geometric_pd", "--animate"]) == 0
    gif = base / "gif"  # the GIF animation whether or not ffmpeg is installed
    from matplotlib import animation

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(animation.writers, "is_available", lambda name: False)
        argv = ["simulate", str(spec), "--out", str(gif), "--t-final", "0.1", "--quiet"]
        assert main([*argv, "--no-plots", "--animate"]) == 0
    ver = base / "ver"
    camp = ROOT / "verify" / "fault_unequal_gamma_spheres.yaml"
    assert main(["verify", str(camp), "--samples", "2000", "--out", str(ver), "--quiet"]) == 0
    return {"simulate": sim / "index.html", "gif": gif / "index.html", "verify": ver / "index.html"}


def _load(browser, path: Path):
    ctx = browser.new_context(viewport={"width": 1200, "height": 900}, offline=True)
    page = ctx.new_page()
    problems: list[str] = []
    page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type in (
        "error", "warning") else None)  # fmt: skip
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url[:80]}"))
    page.goto(path.as_uri(), wait_until="load")
    return ctx, page, problems


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    return struct.unpack(">II", head[16:24])


@pytest.mark.parametrize("which", ["simulate", "gif", "verify"])
def test_page_renders_in_chromium(browser, pages, which, tmp_path):
    ctx, page, problems = _load(browser, pages[which])
    try:
        images = page.evaluate(
            "() => Array.from(document.images).map(i => ({src: i.src.slice(0, 22), "
            "complete: i.complete, w: i.naturalWidth, h: i.naturalHeight}))"
        )
        assert page.evaluate("() => document.scripts.length") == 0
        assert page.evaluate("() => document.querySelectorAll('h2').length") >= 3
        title = page.title()
        if which == "gif":
            assert [i["src"] for i in images] == ["data:image/gif;base64,"]
            assert images[0]["w"] > 100 and images[0]["h"] > 100
        elif which == "simulate":
            # the animation: a GIF, or an MP4 <video> where ffmpeg is installed
            gifs = [i for i in images if i["src"].startswith("data:image/gif")]
            page.wait_for_function(
                "() => Array.from(document.querySelectorAll('video'))"
                ".every(v => v.readyState >= 1 || v.error)",
                timeout=15_000,
            )
            videos = page.evaluate(
                "() => Array.from(document.querySelectorAll('video')).map(v => ({state: "
                "v.readyState, error: v.error && v.error.code, w: v.videoWidth}))"
            )
            assert len(gifs) + len(videos) == 1, (images, videos)
            # 2 x (timeseries, motion3d) + the comparison's 2 + the animation
            assert len(images) + len(videos) == 7, images
            for v in videos:  # HAVE_METADATA, decoded: the MP4 was read
                assert v["error"] is None and v["state"] >= 1 and v["w"] > 100, v
            if gifs:
                assert gifs[0]["w"] > 100 and gifs[0]["h"] > 100
            assert "paper-fig3-spherical-pendulum" in title
        else:
            assert page.evaluate("() => document.body.innerText").count("--replay '") >= 1
            assert page.evaluate("() => document.querySelector('.badge.fail') !== null")
        for i in images:
            assert i["complete"] and i["w"] > 0 and i["h"] > 0, i
        shot = tmp_path / f"{which}.png"
        page.screenshot(path=str(shot), full_page=True)
        w, h = _png_size(shot)
        assert shot.stat().st_size > 10_000 and w >= 1000 and h >= 900
        assert problems == []
    finally:
        ctx.close()


def test_the_browser_sees_a_broken_image(browser, tmp_path):
    """The checks above can fail: a corrupt embedded PNG is caught, and so is a script that
    slipped into a page (the page's Content-Security-Policy blocks it: a console error)."""
    from geocbf_spec.report_html import page as html_page

    bad = tmp_path / "bad.html"
    body = (
        '<figure><img src="data:image/png;base64,iVBORw0KGgoAAAA=" alt="x"></figure>'
        "<script>document.title = 'ran'</script>"
    )
    bad.write_text(html_page("broken", body))
    ctx, page, problems = _load(browser, bad)
    try:
        widths = page.evaluate("() => Array.from(document.images).map(i => i.naturalWidth)")
        assert widths == [0]
        assert page.title() == "broken"  # the script did not run
        assert any("Content Security Policy" in p for p in problems), problems
    finally:
        ctx.close()
