"""Rendering the report: sections to one HTML page (a folder with its images)."""

from __future__ import annotations

import html
from dataclasses import dataclass, field

from .. import __version__


@dataclass(frozen=True)
class Figure:
    """An image of the report (path relative to the report folder), its caption, and an
    optional one-sentence reading computed from the data (shown under the image)."""

    path: str
    caption: str
    reading: str = ""

    @property
    def anchor(self) -> str:
        """The figure's id in the page (for links from the summary)."""
        return "fig-" + self.path.rsplit("/", 1)[-1].rsplit(".", 1)[0]


@dataclass(frozen=True)
class Headline:
    """One headline finding of the summary: a sentence with its number, and the anchor
    (``#id``) of its evidence in the page."""

    text: str
    evidence: str
    evidence_label: str = "evidence"


@dataclass(frozen=True)
class Section:
    """One section: findings computed from results, tables (HTML), figures.

    ``available`` is False when the section has nothing to show (no data); ``missing``
    then says why and the page says "section not available" instead of showing content.
    ``collapsible_body``: the body (long tables) is folded in a ``<details>`` element,
    ``body_label`` its summary line.
    """

    id: str
    title: str
    findings: tuple[str, ...] = ()
    body: str = ""
    figures: tuple[Figure, ...] = ()
    available: bool = True
    missing: str = ""
    seconds: float = 0.0
    data: dict = field(default_factory=dict)
    collapsible_body: bool = False
    body_label: str = "table"


def esc(x) -> str:
    return html.escape(str(x))


def table(header: list[str], rows: list[list], cls: str = "") -> str:
    """A plain HTML table (cells escaped)."""
    head = "".join(f"<th>{esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1180px;
margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;font-size:.82em;margin:.8em 0}
td,th{border:1px solid #ddd;padding:.25em .5em;vertical-align:top;text-align:left}
th{background:#f4f4f4}.findings{background:#f6f9ff;border-left:4px solid #4c72b0;
padding:.5em 1em}.missing{background:#fff4f0;border-left:4px solid #c44e52;padding:.5em 1em}
figure{margin:1.2em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.85em;color:#444}nav a{margin-right:1em}.meta{color:#666;font-size:.85em}
code{background:#f3f3f3;padding:0 .2em}p.reading{font-size:.9em;margin:.2em 0 0 0}
.summary{background:#f7f7f2;border-left:4px solid #E69F00;padding:.5em 1em}
.summary li{margin:.25em 0}details>summary{cursor:pointer;color:#0072B2}
"""

# Runs after load: records, in the DOM, every image's natural size (read by the browser
# test and visible to a reader as the last line of the page).
_JS = """
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var bad = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); });
  var el = document.getElementById('csc-image-check');
  el.setAttribute('data-images', String(imgs.length));
  el.setAttribute('data-broken', String(bad.length));
  el.textContent = 'Images rendered: ' + (imgs.length - bad.length) + ' of ' + imgs.length;
});
"""


def summary_html(headlines: list[Headline]) -> str:
    """The summary block: the headline findings, each linked to its evidence."""
    items = "".join(f"<li>{esc(h.text)} <a href='#{esc(h.evidence)}'>"
                    f"[{esc(h.evidence_label)}]</a></li>" for h in headlines)
    return (f"<section id='summary' class='summary'><h2>Summary</h2><ol>{items}</ol>"
            "</section>")


def render(title: str, sections: list[Section], meta: dict,
           headlines: list[Headline] | None = None) -> str:
    """The whole page (self-contained: no network resource; images are local files)."""
    nav = " ".join(f'<a href="#{s.id}">{esc(s.title)}</a>' for s in sections)
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             f"<meta name='viewport' content='width=device-width, initial-scale=1'>"
             f"<link rel='icon' href='data:,'>"
             f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>",
             f"<h1>{esc(title)}</h1>",
             f"<p class='meta'>csc_analysis {esc(__version__)}; generated "
             f"{esc(meta.get('generated_utc', ''))}; mode {esc(meta.get('mode', ''))}; "
             f"total {meta.get('seconds', 0):.0f} s.</p><nav>{nav}</nav>"]
    if headlines:
        parts.append(summary_html(headlines))
    for s in sections:
        parts.append(f"<section id='{esc(s.id)}'><h2>{esc(s.title)}</h2>")
        if not s.available:
            parts.append(f"<p class='missing'>Section not available: {esc(s.missing)}.</p>"
                         "</section>")
            continue
        if s.findings:
            parts.append("<div class='findings'><p><b>Findings.</b> "
                         + " ".join(esc(f) for f in s.findings) + "</p></div>")
        if s.body and s.collapsible_body:
            parts.append(f"<details id='{esc(s.id)}-table'><summary>{esc(s.body_label)}"
                         f"</summary>{s.body}</details>")
        else:
            parts.append(s.body)
        for f in s.figures:
            reading = f"<p class='reading'><b>Reading.</b> {esc(f.reading)}</p>" if f.reading \
                else ""
            parts.append(f"<figure id='{esc(f.anchor)}'><img src='{esc(f.path)}' "
                         f"alt='{esc(f.caption[:80])}'>{reading}"
                         f"<figcaption>{esc(f.caption)}</figcaption></figure>")
        parts.append(f"<p class='meta'>Section computed in {s.seconds:.1f} s.</p></section>")
    parts.append("<p id='csc-image-check' class='meta' data-images='' data-broken=''>"
                 "Images not checked yet.</p>")
    parts.append(f"<script>{_JS}</script></body></html>")
    return "\n".join(parts)
