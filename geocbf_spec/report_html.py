"""``DIR/index.html``: one self-contained page per ``simulate --out`` or ``verify --out`` run.

The page holds everything the run wrote that a person reads -- the summary tables, every plot,
the animation, the verdicts, the counterexamples with their replay commands and the input text
(spec, campaign) -- with every image and video embedded as a ``data:`` URI and the CSS inline. It
needs no script and loads nothing from anywhere (a ``Content-Security-Policy`` meta tag forbids
scripts and remote resources, so the page stays inert even opened from an untrusted folder).

Every piece of user text (spec, constraint and campaign names, file names, the spec itself)
goes through :func:`text`: control characters made visible (:func:`geocbf_spec.textsafe.
for_terminal`), then :func:`html.escape`. Nothing of it is ever markup, an attribute name or a
URL; the only attribute values built from data are the ``data:`` URIs (base64) and escaped
``alt`` text.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .textsafe import for_terminal

__all__ = [
    "INDEX",
    "MAX_EMBED_BYTES",
    "input_texts",
    "page",
    "product_verify_page",
    "simulate_page",
    "sweep_page",
    "text",
    "verify_page",
    "write_page",
]

INDEX = "index.html"
"""Name of the page in a run folder."""
MAX_EMBED_BYTES = 48 * 1024 * 1024
"""Largest image or video embedded in the page; a larger one is named (it stays in the folder),
not embedded."""
MAX_LISTED = 50
"""Rows of a long list (counterexamples, events) shown; the rest are counted."""

_MIME = {".png": "image/png", ".gif": "image/gif", ".mp4": "video/mp4"}

_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0;color:#1b1f24;
background:#fafbfc;line-height:1.45}
main{max-width:1200px;margin:0 auto;padding:1.2rem 1.5rem 3rem}
h1{font-size:1.5rem;margin:.2rem 0 .6rem}h2{font-size:1.2rem;margin-top:2rem;
border-bottom:1px solid #d0d7de;padding-bottom:.2rem}h3{font-size:1rem;margin-top:1.2rem}
table{border-collapse:collapse;margin:.5rem 0;font-size:.88rem;background:#fff}
th,td{border:1px solid #d0d7de;padding:.25rem .5rem;text-align:left;vertical-align:top}
th{background:#f0f3f6}td.num{text-align:right;font-variant-numeric:tabular-nums}
pre{background:#f6f8fa;border:1px solid #d0d7de;padding:.6rem;overflow-x:auto;font-size:.8rem;
white-space:pre-wrap;word-break:break-all}
code{font-size:.82rem}
figure{margin:1rem 0;background:#fff;border:1px solid #d0d7de;padding:.5rem}
figure img,figure video{max-width:100%;height:auto;display:block}
figcaption{font-size:.85rem;color:#57606a;margin-top:.3rem}
.badge{display:inline-block;padding:.1rem .55rem;border-radius:.8rem;font-weight:600;
font-size:.85rem;color:#fff;background:#6e7781}
.pass,.yes,.optimal{background:#1a7f37}.fail,.no{background:#cf222e}
.inconclusive{background:#bf8700}.meta{color:#57606a;font-size:.88rem}
.note{color:#57606a;font-size:.85rem}
"""

_CSP = (
    "default-src 'none'; img-src data:; media-src data:; style-src 'unsafe-inline'; "
    "base-uri 'none'; form-action 'none'"
)
_BADGES = {"pass", "fail", "inconclusive", "yes", "no"}
"""The CSS classes a badge may carry (a fixed set: never a class name from data)."""


# ---------------------------------------------------------------------------------- pieces
def text(value: object, limit: int | None = 1000) -> str:
    """User text as HTML character data: control characters escaped, cut after ``limit``
    characters, then :func:`html.escape` (quotes too: safe in an attribute value)."""
    return html.escape(for_terminal(value, limit), quote=True)


def block(value: object) -> str:
    """Text of several lines (a spec, a text report) in a ``<pre>``, escaped."""
    return f"<pre>{html.escape(for_terminal(value, None, keep_newlines=True), quote=True)}</pre>"


def number(x: Any, fmt: str = ".4g") -> str:
    """A number for a table cell (``n/a`` for None, NaN or anything else)."""
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int | float) and math.isfinite(x):
        return format(x, fmt)
    return "n/a" if x is None else text(x, 60)


def badge(word: str) -> str:
    """A coloured label (its class only from :data:`_BADGES`)."""
    cls = word.lower() if word.lower() in _BADGES else ""
    return f'<span class="badge {cls}">{text(word, 40)}</span>'


def table(
    headers: Sequence[str], rows: Iterable[Sequence[str]], numeric: Sequence[int] = ()
) -> str:
    """A table of HTML cells: ``headers`` are escaped here, every cell must be HTML already
    (made with :func:`text`, :func:`number`, :func:`badge`)."""
    head = "".join(f"<th>{text(h)}</th>" for h in headers)
    body = []
    for r in rows:
        cells = "".join(
            f'<td class="num">{c}</td>' if i in numeric else f"<td>{c}</td>"
            for i, c in enumerate(r)
        )
        body.append(f"<tr>{cells}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def embed(path: Path, caption: str) -> str:
    """An image (PNG, GIF) or a video (MP4) embedded as a ``data:`` URI in a ``<figure>``."""
    path = Path(path)
    mime = _MIME.get(path.suffix.lower())
    cap = text(caption)
    try:
        size = os.stat(path).st_size
    except OSError as exc:
        return f'<p class="note">{text(path.name)} could not be read: {text(exc.strerror)}</p>'
    if mime is None or size > MAX_EMBED_BYTES:
        why = "not an image" if mime is None else f"{size / 2**20:.0f} MB, too large to embed"
        return f'<p class="note">{text(path.name)} ({why}) is in the run folder.</p>'
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    uri = f"data:{mime};base64,{data}"
    if mime.startswith("video/"):
        media = f'<video controls muted loop autoplay playsinline src="{uri}"></video>'
    else:
        media = f'<img src="{uri}" alt="{cap}">'
    return f"<figure>{media}<figcaption>{cap} ({text(path.name)})</figcaption></figure>"


def page(title: str, body: str) -> str:
    """A whole HTML document: ``title`` is user text (escaped here), ``body`` HTML."""
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{text(title, 200)}</title><style>{_CSS}</style></head>"
        f"<body><main>{body}</main></body></html>\n"
    )


def write_page(path: Path, title: str, body: str) -> Path:
    """Write :func:`page` to ``path`` atomically (:func:`geocbf_spec.io.write_text`)."""
    from .io import write_text

    write_text(Path(path), page(title, body))
    return Path(path)


def input_texts(path: str | os.PathLike[str], campaign: Any = None) -> list[tuple[str, str]]:
    """``[(file name, its text)]`` of a run's input: the spec, or a campaign and its spec.

    Read with :func:`geocbf_spec.spec.read_spec_bytes` (a regular file of bounded size); a file
    that cannot be read again is listed with the reason instead of its text.
    """
    from .errors import GeocbfError
    from .spec import read_spec_bytes

    files = [Path(path)]
    if campaign is not None:
        files.append((Path(path).parent / str(campaign.spec)).resolve())
    out = []
    for f in files:
        try:
            out.append((str(f), read_spec_bytes(f).decode("utf-8", errors="replace")))
        except GeocbfError as exc:
            out.append((str(f), f"(not shown: {exc})"))
    return out


def _inputs(texts: Sequence[tuple[str, str]]) -> str:
    parts = ["<h2>Input</h2>"]
    for name, body in texts:
        parts.append(f"<h3><code>{text(name)}</code></h3>{block(body)}")
    return "".join(parts)


def _header(title: str, lines: Sequence[str]) -> str:
    meta = "".join(f'<div class="meta">{line}</div>' for line in lines)
    from .io import package_version

    stamp = datetime.now(UTC).isoformat(timespec="seconds")
    return (
        f"<h1>{title}</h1>{meta}"
        f'<div class="meta">geocbf {text(package_version())}, written {text(stamp)}</div>'
    )


# -------------------------------------------------------------------------------- simulate
def _min(xs: Any) -> Any:
    vals = [x for x in (xs or []) if isinstance(x, int | float)]
    return min(vals) if vals else None


def simulate_page(
    root: Path,
    spec: Any,
    summaries: Sequence[dict[str, Any]],
    texts: Sequence[tuple[str, str]],
    animation: Path | None = None,
) -> str:
    """The body of a ``simulate`` run's page.

    Parameters
    ----------
    root
        The run folder (the plots of one controller are in it, of several in ``root/<kind>``,
        their comparison in ``root``).
    spec
        The spec of the run.
    summaries
        The ``summary.json`` of each controller (their ``plots`` entries name the figures).
    texts
        :func:`input_texts` of the spec.
    animation
        The animation file, if one was written.
    """
    root = Path(root)
    several = len(summaries) > 1
    lines = [
        f"spec file <code>{text(summaries[0].get('spec', '') if summaries else '')}</code>, "
        f"manifold {text(spec.system.manifold)}, controllers "
        + ", ".join(text(s["controller"]) for s in summaries)
    ]
    parts = [_header(f"simulate: {text(spec.name)}", lines), "<h2>Summary</h2>"]
    rows = []
    for s in summaries:
        counts = ", ".join(f"{text(k)} {int(v)}" for k, v in s.get("status_counts", {}).items())
        rows.append(
            [
                text(s["controller"]),
                badge("yes" if s["safe"] else "no"),
                number(_min(s.get("min_g"))),
                number(s.get("final_tracking_error")),
                number(s.get("max_manifold_error"), ".2e"),
                number(s.get("infeasible_steps")),
                number(s.get("max_abs_u")),
                number(s.get("median_step_time_us"), ".0f"),
                number(s.get("t_final")),
                text(s.get("stop_reason", "")),
                counts,
            ]
        )
    parts.append(
        table(
            [
                "controller",
                "safe",
                "min g",
                "final error",
                "max manifold error",
                "fallback steps",
                "max |u_j| (inf-norm)",
                "median step [us]",
                "t final [s]",
                "stop",
                "status counts",
            ],
            rows,
            numeric=(2, 3, 4, 5, 6, 7, 8),
        )
    )
    parts.append(
        '<p class="note">safe: every g_i >= 0 along the run; min g over all constraints; final '
        "error d(q, q_d) at the end; fallback steps: steps whose QP fell back.</p>"
    )
    names = list(summaries[0].get("constraints", [])) if summaries else []
    if names:
        parts.append("<h3>Per constraint: min g_i and min h_i</h3>")
        heads = ["constraint"] + [
            f"{s['controller']}: {w}" for s in summaries for w in ("min g", "min h")
        ]
        crow = []
        for i, n in enumerate(names):
            cells = [text(n)]
            for s in summaries:
                g, h = s.get("min_g") or [], s.get("min_h") or []
                cells += [
                    number(g[i] if i < len(g) else None),
                    number(h[i] if i < len(h) else None),
                ]
            crow.append(cells)
        parts.append(table(heads, crow, numeric=tuple(range(1, len(heads)))))
    for s in summaries:
        events = s.get("events") or []
        if events:
            parts.append(f"<h3>Events of {text(s['controller'])} ({len(events)})</h3>")
            cols = list(dict.fromkeys(k for e in events[:MAX_LISTED] for k in e))
            erows = [
                [number(e.get(c)) if not isinstance(e.get(c), str) else text(e[c]) for c in cols]
                for e in events[:MAX_LISTED]
            ]
            parts.append(table(cols, erows))
            if len(events) > MAX_LISTED:
                parts.append(f'<p class="note">... and {len(events) - MAX_LISTED} more</p>')
    if animation is not None:
        parts.append("<h2>Animation</h2>" + embed(animation, "the motion, coloured by status"))
    parts.append("<h2>Plots</h2>")
    if several:
        for name in ("timeseries.png", "motion3d.png"):
            if (root / name).is_file():
                parts.append(embed(root / name, f"all controllers: {name[:-4]}"))
    for s in summaries:
        folder = root / str(s["controller"]) if several else root
        for name in s.get("plots", []):
            p = folder / Path(str(name)).name
            if p.is_file():
                parts.append(embed(p, f"{s['controller']}: {p.stem}"))
    if not any("plots" in s for s in summaries):
        parts.append('<p class="note">no plots (--no-plots)</p>')
    parts.append(_inputs(texts))
    return "".join(parts)


# ---------------------------------------------------------------------------------- verify
def _replay(prefix: str | None, ce: dict[str, Any]) -> str:
    state = json.dumps({"q": ce.get("q"), "v": ce.get("v"), "t": ce.get("t")})
    return f"{prefix} '{state}'" if prefix else state


def verify_page(
    report: Any,
    texts: Sequence[tuple[str, str]],
    replay: str | None,
    images: Sequence[tuple[Path, str]] = (),
) -> str:
    """The body of a ``verify`` run's page: the verdict, the checks, the certificate, the
    counterexamples with their replay commands (``replay`` is the command prefix, e.g.
    ``geocbf verify SPEC --replay``), the campaign comparison, the figures ``images`` (paths
    with their alt texts), the text report and the input."""
    d = report.data
    spec = d["spec"]
    dom = d["domain"]
    lines = [
        f"manifold {text(spec['manifold'])}, source <code>{text(spec.get('source') or '')}</code>",
        f"domain {text(dom['description'])}; drawn {number(dom['drawn'])}, in C "
        f"{number(dom['accepted'])}; input box {text(dom['input_box']['source'])}",
    ]
    parts = [
        _header(f"verify: {text(spec['name'])} {badge(d['verdict'])}", lines),
        "<h2>Checks</h2>",
    ]
    rows = [
        [text(name), badge(str(c["status"]).lower()), text(c.get("summary", ""))]
        for name, c in d["checks"].items()
    ]
    parts.append(table(["check", "status", "summary"], rows))
    cert = d.get("certificate", {})
    parts.append(f"<h2>Certificate</h2><p>{text(cert.get('statement', ''))}</p>")
    if cert.get("assumptions"):
        parts.append("<ul>" + "".join(f"<li>{text(a)}</li>" for a in cert["assumptions"]))
        parts.append("</ul>")
    camp = d.get("campaign")
    if camp:
        parts.append(
            f"<h2>Campaign {text(camp['name'])}</h2><p>expected "
            f"{text('/'.join(camp['expected_verdicts']))}, got {text(d['verdict'])}: "
            f"{badge('yes' if camp['matches'] else 'no')} "
            f"{'matches' if camp['matches'] else 'does not match'}</p>"
        )
        if camp.get("mismatches"):
            parts.append("<ul>" + "".join(f"<li>{text(m)}</li>" for m in camp["mismatches"]))
            parts.append("</ul>")
    ces = report.counterexamples
    parts.append(f"<h2>Counterexamples ({len(ces)})</h2>")
    if ces:
        crow = []
        for k, ce in enumerate(ces[:MAX_LISTED]):
            crow.append(
                [
                    number(k + 1),
                    number(ce.get("margin")),
                    number(ce.get("linprog_margin")),
                    text(ce.get("qp_status")),
                    text(ce.get("where", "")),
                    number(ce.get("distance_to_D")),
                    text(", ".join(map(str, ce.get("binding_rows", [])))),
                    f"<code>{text(_replay(replay, ce), None)}</code>",
                ]
            )
        parts.append(
            table(
                ["#", "margin", "linprog", "QP status", "where", "distance to D", "rows", "replay"],
                crow,
                numeric=(0, 1, 2, 5),
            )
        )
        if len(ces) > MAX_LISTED:
            parts.append(f'<p class="note">... and {len(ces) - MAX_LISTED} more in report.json</p>')
    else:
        parts.append("<p>none</p>")
    if images:
        parts.append("<h2>Figures</h2><ul>")
        parts.extend(
            f"<li><code>{text(Path(path).name)}</code>: {text(alt)}</li>" for path, alt in images
        )
        parts.append("</ul>")
        parts.extend(embed(path, alt) for path, alt in images)
    parts.append("<h2>Text report</h2>" + block(report.text(replay=replay)))
    parts.append(_inputs(texts))
    return "".join(parts)


def product_verify_page(
    rep: dict[str, Any],
    texts: Sequence[tuple[str, str]],
    images: Sequence[tuple[Path, str]] = (),
) -> str:
    """The body of a product spec's ``verify --out`` page (the report ``rep`` of
    :func:`geocbf_spec.verify.product.verify_product_spec`): the verdict, the checks, the
    certificate, every check's counterexamples with their per-body states, the figures
    ``images`` and the input."""
    dom = rep.get("domain", {})
    lines = [
        f"product manifold {text(rep.get('manifold', ''))}",
        f"domain {text(dom.get('description', ''))}; input box "
        f"{text(dom.get('input_box_source', ''))}",
    ]
    parts = [
        _header(f"verify: {text(rep.get('spec_name', ''))} {badge(str(rep['verdict']))}", lines),
        f"<p>{text(rep.get('reason', ''))}</p><h2>Checks</h2>",
    ]
    rows = [
        [text(name), badge(str(status)), text(rep.get(name, {}).get("summary", ""))]
        for name, status in rep.get("checks", {}).items()
    ]
    parts.append(table(["check", "status", "summary"], rows))
    cert = rep.get("certificate", {})
    bb = cert.get("branch_and_bound") or {}
    parts.append(
        f"<h2>Certificate</h2><p>{text(cert.get('kind', ''))}"
        + (f"; certify: {text(bb.get('summary', ''))}" if bb else "")
        + "</p>"
    )
    feas = rep.get("feasibility", {})
    ces = [
        *(("sampling", c) for c in feas.get("counterexamples", [])),
        *(
            ("falsification", c)
            for c in (feas.get("falsification") or {}).get("counterexamples", [])
        ),
        *(("on D", c) for c in rep.get("singular_set", {}).get("counterexamples", [])),
    ]
    parts.append(f"<h2>Counterexamples ({len(ces)})</h2>")
    if ces:
        crow = [
            [
                number(k + 1),
                number(ce.get("margin")),
                number(ce.get("linprog_margin")),
                text(ce.get("qp_status")),
                text(found),
                text(", ".join(map(str, ce.get("binding_rows", [])))),
                f"<code>{text(_replay(None, ce), None)}</code>",
            ]
            for k, (found, ce) in enumerate(ces[:MAX_LISTED])
        ]
        parts.append(
            table(
                ["#", "margin", "linprog", "QP status", "found by", "rows", "state per body"],
                crow,
                numeric=(0, 1, 2),
            )
        )
        if len(ces) > MAX_LISTED:
            parts.append(f'<p class="note">... and {len(ces) - MAX_LISTED} more in report.json</p>')
    else:
        parts.append("<p>none</p>")
    if images:
        parts.append("<h2>Figures</h2><ul>")
        parts.extend(
            f"<li><code>{text(Path(path).name)}</code>: {text(alt)}</li>" for path, alt in images
        )
        parts.append("</ul>")
        parts.extend(embed(path, alt) for path, alt in images)
    parts.append(_inputs(texts))
    return "".join(parts)


def sweep_page(
    root: Path,
    name: str,
    rows: Sequence[dict[str, Any]],
    keys: Sequence[str],
    texts: Sequence[tuple[str, str]],
) -> str:
    """The body of a sweep's page: the table of variants, ``sweep.png``, each variant's checks
    and counterexample count (``root/variants/variant_<k>.json``) and the input."""
    root = Path(root)
    verdicts = [str(r.get("verdict")) for r in rows]
    summary = (
        f"{len(rows)} variants of {text(', '.join(keys))}: {verdicts.count('pass')} pass, "
        f"{verdicts.count('fail')} fail, {verdicts.count('inconclusive')} inconclusive"
    )
    parts = [_header(f"verify sweep: {text(name)}", [summary]), "<h2>Variants</h2>"]
    cols = list(rows[0]) if rows else []
    body = []
    for r in rows:
        cells = []
        for c in cols:
            v = r[c]
            cells.append(
                badge(v) if c == "verdict" else number(v) if not isinstance(v, str) else text(v)
            )
        body.append(cells)
    parts.append(table(cols, body))
    if (root / "sweep.png").is_file():
        parts.append(embed(root / "sweep.png", "verdict and minimum margin of each variant"))
    for k in range(len(rows)):
        p = root / "variants" / f"variant_{k}.json"
        try:
            d = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        checks = ", ".join(f"{text(n)} {text(c['status'])}" for n, c in d["checks"].items())
        n_ce = len(d["feasibility"]["counterexamples"]) + len(d["singular_set"]["counterexamples"])
        parts.append(
            f"<h3>variant {k} {badge(d['verdict'])}</h3><p>{checks}; {n_ce} counterexample(s) "
            f"in <code>variants/variant_{k}.json</code></p>"
        )
    parts.append(_inputs(texts))
    return "".join(parts)
