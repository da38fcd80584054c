"""The built documentation seen as a reader sees it: headless Chromium on four pages.

Run by ``scripts/docs.sh`` (and so by ``.ci/run``'s docs step) after the build, not by the
test suite: it needs the built site (``CSC_DOCS_SITE``, default ``docs/_build/html``).

For the index, one API page, one notebook page with a rendered figure and the errata page,
:func:`csc_analysis.report.browser.check_in_browser` (the report test's checker) records
console errors (a failed script, stylesheet, font or image load is one), the images and the
links; every internal link must name an existing file and, with a ``#fragment``, an ``id``
on that page. The same link check runs over every page of the site without the browser.
Negative controls: a page with a broken link, a missing image and a console error must be
caught by the same checks.
"""

from __future__ import annotations

import os
import re
from functools import cache
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

from csc_analysis.report.browser import check_in_browser, find_chromium

SITE = Path(os.environ.get("CSC_DOCS_SITE", Path(__file__).parent / "_build" / "html")).resolve()
PAGES = {
    "index": "index.html",
    "api": "generated/api/csc_analysis.model.links.html",
    "notebook": "generated/notebooks/04_sensitivity_maps.html",
    "errata": "generated/errata.html",
}

pytestmark = pytest.mark.skipif(find_chromium() is None, reason="no chromium on PATH")


class _Anchors(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.ids: set[str] = set()
        self.hrefs: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for key in ("id", "name"):
            if a.get(key):
                self.ids.add(a[key])
        if tag == "a" and a.get("href"):
            self.hrefs.append(a["href"])


@cache
def _parse(path: Path) -> _Anchors:
    p = _Anchors()
    p.feed(path.read_text(errors="replace"))
    return p


def broken_links(page: Path, hrefs, root: Path = SITE) -> list[str]:
    """The internal links of ``page`` that name a missing file or a missing ``#id``.

    ``hrefs`` are as the page has them or as the browser resolved them (``file://`` URLs);
    other schemes (``https:``, ``mailto:``) are not internal and not checked."""
    bad = []
    for href in hrefs:
        u = urlsplit(href)
        if u.scheme not in ("", "file"):
            continue
        target = Path(unquote(u.path)) if u.scheme == "file" else (
            page if not u.path else (page.parent / unquote(u.path)))
        target = target.resolve()
        if target.is_dir():
            target = target / "index.html"
        if not target.is_file():
            bad.append(f"{href} (no file {target})")
        elif u.fragment and target.suffix == ".html" and \
                unquote(u.fragment) not in _parse(target).ids:
            bad.append(f"{href} (no id {u.fragment!r} in {target.name})")
        elif root not in target.parents and target != root:
            bad.append(f"{href} (outside the site)")
    return bad


@pytest.fixture(scope="module")
def seen(tmp_path_factory):
    assert (SITE / "index.html").is_file(), f"no built site at {SITE}: bash scripts/docs.sh"
    out = tmp_path_factory.mktemp("docs-shots")
    return {k: check_in_browser(SITE / v, out / f"{k}.png") for k, v in PAGES.items()}


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", list(PAGES))
def test_page_loads_clean(seen, name):
    res = seen[name]
    assert res.console_errors == (), res.console_errors
    assert res.broken_images == (), res.broken_images
    assert res.links, "a page of the site has links"
    assert broken_links(SITE / PAGES[name], res.links) == []
    shot = res.screenshot.read_bytes()
    assert shot[:8] == b"\x89PNG\r\n\x1a\n" and len(shot) > 10_000
    assert "csc_analysis" in res.title


def test_notebook_page_shows_its_figures(seen):
    """The notebook page carries the figures its execution drew, decoded by the browser."""
    figures = [i for i in seen["notebook"].images if i["src"].startswith("../../_images/")
               or "/_images/" in i["src"]]
    assert len(figures) >= 3, seen["notebook"].images
    assert all(i["naturalWidth"] > 300 and i["naturalHeight"] > 150 for i in figures)


def test_api_page_documents_the_module(seen):
    text = (SITE / PAGES["api"]).read_text()
    for name in ("effective_capacity", "service_rate", "bandwidth_exponent"):
        assert f'id="csc_analysis.model.links.{name}"' in text


def test_errata_page_links_every_row():
    """Each row links its derivation module, its function and its test, and they resolve."""
    text = (SITE / PAGES["errata"]).read_text()
    body = text[text.index("<tbody>"):text.index("</tbody>")]
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", body, re.S)
    assert len(rows) >= 39
    for row in rows:
        hrefs = re.findall(r'href="([^"]+)"', row)
        assert any("derivations." in h for h in hrefs), row
        assert any("csc_analysis." in h for h in hrefs), row
        assert any("tests.html#test-" in h for h in hrefs), row
        assert broken_links(SITE / PAGES["errata"], hrefs) == []


def test_every_internal_link_of_the_site_resolves():
    pages = sorted(SITE.rglob("*.html"))
    assert len(pages) > 50
    bad = {str(p.relative_to(SITE)): b for p in pages
           if (b := broken_links(p, _parse(p).hrefs))}
    assert bad == {}


@pytest.mark.timeout(120)
def test_the_checks_catch_a_broken_page(tmp_path):
    """Negative control: a broken link, a missing anchor, a missing image, a console error."""
    (tmp_path / "other.html").write_text("<html><body id='here'>x</body></html>")
    page = tmp_path / "bad.html"
    page.write_text("<html><head><title>csc_analysis bad</title></head><body>"
                    "<a href='missing.html'>a</a><a href='other.html#nowhere'>b</a>"
                    "<a href='other.html#here'>c</a><img src='missing.png'>"
                    "<script>console.error('boom 42')</script></body></html>")
    res = check_in_browser(page, tmp_path / "bad.png")
    assert any("boom 42" in e for e in res.console_errors)
    assert len(res.broken_images) == 1
    bad = broken_links(page, res.links, root=tmp_path)
    assert len(bad) == 2 and "missing.html" in bad[0] and "nowhere" in bad[1]
    assert len(broken_links(page, _parse(page).hrefs, root=tmp_path)) == 2  # static too
