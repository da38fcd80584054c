"""The report's summary: five to eight headline findings, each a sentence with its number
and a link to its evidence in the page.

Each section may put its own headlines in ``Section.data["headlines"]`` as a list of
``(sentence, anchor)`` pairs (the anchor of a figure, table or section of the page);
sections without one contribute their first finding, linked to the section. Sections
that are not available contribute nothing (they say why in their own place).
"""

from __future__ import annotations

import re

from .html import Headline, Section

MIN_HEADLINES, MAX_HEADLINES = 5, 8

#: order in which sections' headlines are taken (others follow in page order)
PRIORITY = ("maps", "bounds", "certify", "stability", "reproduction", "errata", "fleet",
            "queues", "scenario")


def _first_sentence(text: str) -> str:
    m = re.match(r"(.+?\.)(\s|$)", text)
    return m.group(1) if m else text


def headlines(sections: list[Section]) -> list[Headline]:
    """Collect the headlines (at most :data:`MAX_HEADLINES`), in :data:`PRIORITY` order,
    round-robin over sections so every available section is represented."""
    by_id = {s.id: s for s in sections if s.available}
    order = [i for i in PRIORITY if i in by_id] + [s.id for s in sections
                                                   if s.available and s.id not in PRIORITY]
    queues: list[list[Headline]] = []
    for sid in order:
        s = by_id[sid]
        items = s.data.get("headlines")
        if items:
            queues.append([Headline(t, a, _label(a, s)) for t, a in items])
        elif s.findings:
            queues.append([Headline(_first_sentence(s.findings[0]), s.id, s.title)])
    out: list[Headline] = []
    while len(out) < MAX_HEADLINES and any(queues):
        for q in queues:
            if q and len(out) < MAX_HEADLINES:
                out.append(q.pop(0))
    return out


def _label(anchor: str, s: Section) -> str:
    for f in s.figures:
        if f.anchor == anchor:
            return f"figure {f.path.rsplit('/', 1)[-1]}"
    return "table" if anchor.endswith("-table") else s.title
