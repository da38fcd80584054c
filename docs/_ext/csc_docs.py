"""The Sphinx extension that makes the generated pages of the csc_analysis documentation.

At ``builder-inited``, before any page is read, it runs (two at a time, each in its own
process under ``nice``; the machine has two cores):

* every notebook of ``notebooks/``, in fast mode, into ``generated/notebooks/``
  (:mod:`csc_notebooks`);
* :func:`derivations.framework.run_all`, whose rows become ``generated/errata.md``: one row
  per finding, linked to its derivation module, its package function (API reference) and its
  test (``generated/tests.md``, which shows each cited test's source);

and writes ``generated/cli_commands.md`` from the ``csc`` parser itself (every sub-command,
its ``--help``). A package function the errata cite is documented even when private
(``autodoc-skip-member``), so every row's link resolves; a cited function or test that does
not exist is a build error at the row.

Failures are Sphinx errors with a location (``notebooks/NAME.ipynb:cell N``,
``derivations/NAME.py``), which ``-W`` turns into a failed build; no stack trace.

Set ``CSC_DOCS_REUSE=1`` to keep the executed notebooks and the errata of a previous build
(for editing the prose; CI and ``scripts/docs.sh`` always recompute).
"""

from __future__ import annotations

import ast
import json
import logging as logging_
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from functools import cache
from pathlib import Path

from docutils import nodes
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
log = logging.getLogger(__name__)
_CITED: set[str] = set()

_ERRATA_JOB = """
import json, os, sys
os.nice(10)
from derivations.framework import run_all
rows = run_all()
tmp = sys.argv[1] + ".tmp"
with open(tmp, "w") as f:  # numpy scalars as Python numbers
    json.dump(rows, f, default=lambda o: o.item() if hasattr(o, "item") else str(o))
os.replace(tmp, sys.argv[1])
"""


def _run_jobs(jobs: list[tuple[str, list[str], Path]], workers: int) -> dict[str, dict]:
    """Run ``(name, argv, result_file)`` jobs, ``workers`` at a time; returns per name the
    return code, stderr tail and seconds."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep)
    pending, running, done = list(jobs), {}, {}
    while pending or running:
        while pending and len(running) < workers:
            name, argv, _ = pending.pop(0)
            err = tempfile.TemporaryFile()
            running[name] = (subprocess.Popen(argv, env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                                              stderr=err), err, time.perf_counter())
        for name, (proc, err, t0) in list(running.items()):
            if proc.poll() is None:
                continue
            err.seek(0)
            tail = err.read().decode(errors="replace").strip().splitlines()[-8:]
            err.close()
            done[name] = {"rc": proc.returncode, "stderr": "\n".join(tail),
                          "seconds": time.perf_counter() - t0}
            del running[name]
        time.sleep(0.2)
    return done


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _test_label(test: str) -> str:
    file, _, name = test.partition("::")
    return "test-" + Path(file).stem.replace("_", "-") + "-" + name.replace("_", "-")


def _row_anchors(rows: list[dict]) -> list[str]:
    """One anchor per row: ``erratum-<label>``, then ``-2``, ``-3`` for a repeated label."""
    seen: dict[str, int] = {}
    out = []
    for r in rows:
        slug = re.sub(r"[^a-z0-9]+", "-", r["label"].lower()).strip("-")
        k = seen[slug] = seen.get(slug, 0) + 1
        out.append(f"erratum-{slug}" + ("" if k == 1 else f"-{k}"))
    return out


def errata_page(rows: list[dict]) -> str:
    """The errata page (MyST) for the rows of :func:`derivations.framework.run_all`."""
    from collections import Counter

    counts = Counter(r["verdict"] for r in rows)
    failed = [r["label"] for r in rows if r["check"] != "passed"]
    out = ["# Errata", "",
           "Generated at build time from `derivations.framework.run_all()` (the same table as "
           "`csc derivations` and `derivations/README.md`). Each row is one finding about one "
           "labelled result of the paper (its `\\label` name): the verdict, the numerical "
           "effect at Table II (relative change `(printed - derived) / derived` of the quantity "
           "named in *effect on*), whether every sympy check of the row passed, and the "
           "derivation module, package function and test that cover it.", "",
           f"{len(rows)} findings on {len({r['label'] for r in rows})} labels: "
           + ", ".join(f"{n} {v}" for v, n in sorted(counts.items())) + "; "
           + (f"checks failed: {', '.join(failed)}." if failed else "every check passed."), "",
           "| label | verdict | effect | check | derivation | function | test |",
           "|---|---|---|---|---|---|---|"]
    anchors = _row_anchors(rows)
    for r, anchor in zip(rows, anchors, strict=True):
        mod = Path(r["derivation"]).with_suffix("").as_posix().replace("/", ".")
        effect = "undefined" if r["effect"] is None else f"{r['effect']:+.2e}"
        name = r["test"].partition("::")[2]
        out.append("| " + " | ".join([
            f"[`{r['label']}`](#{anchor})", r["verdict"], effect, r["check"],
            f"{{py:mod}}`~{mod}`", f"{{py:obj}}`~{r['function']}`",
            f"{{ref}}`{name} <{_test_label(r['test'])}>`"]) + " |")
    out += ["", "## The findings", ""]
    for r, anchor in zip(rows, anchors, strict=True):
        k = anchor.rsplit("-", 1)[-1]
        out += [f"({anchor})=", f"### `{r['label']}`" + (f" ({k})" if k.isdigit() else ""),
                "", f"**{r['verdict']}** -- {r['note']}", "",
                f"Effect at Table II: {r['effect_note'] or 'none stated'}.", "",
                f"Printed: ${r['printed']}$", "", f"Derived: ${r['derived']}$", "",
                "Checks: " + "; ".join(f"{c['name']} ({'passed' if c['passed'] else 'FAILED'})"
                                       for c in r["checks"]) + ".", ""]
    out += ["```{toctree}", ":hidden:", "", "tests", "```", ""]
    return "\n".join(out)


def tests_page(rows: list[dict]) -> tuple[str, list[str]]:
    """The page showing the source of every test the errata cite; and the missing tests."""
    by_file: dict[str, list[str]] = {}
    for r in rows:
        file, _, name = r["test"].partition("::")
        if name not in by_file.setdefault(file, []):
            by_file[file].append(name)
    out = ["# Tests cited by the errata", "",
           "The source of each test an errata row names (an independent reference: closed "
           "form, mpmath, quadrature, brute force or Monte Carlo).", ""]
    missing = []
    for file in sorted(by_file):
        path = ROOT / file
        names = set()
        if path.exists():
            tree = ast.parse(path.read_text())
            names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
        out += [f"## `{file}`", ""]
        for name in sorted(by_file[file]):
            if name not in names:
                missing.append(f"{file}::{name}")
                continue
            out += [f"({_test_label(file + '::' + name)})=", f"### `{name}`", "",
                    f"```{{literalinclude}} ../../{file}", ":pyobject: " + name,
                    ":language: python", "```", ""]
    return "\n".join(out), missing


def cli_page() -> str:
    """Every ``csc`` sub-command with its ``--help``, from the parser itself."""
    import argparse

    from csc_analysis.cli import build_parser

    os.environ["COLUMNS"] = "96"
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help for a in sub._choices_actions}
    out = []
    for name, p in sub.choices.items():
        out += [f"### `csc {name}`", "", helps.get(name) or "", "", "```text",
                p.format_help().rstrip(), "```", ""]
    return "\n".join(out)


def _importable(dotted: str) -> bool:
    """Whether ``dotted`` (module path, then attributes) names an existing object."""
    import importlib

    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def _where(relpath: str, needle: str) -> str:
    """``/abs/path:line`` of the first line of ``relpath`` holding ``needle`` (else line 1)."""
    path = ROOT / relpath
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return f"{path}:1"
    return f"{path}:{next((i for i, t in enumerate(lines, 1) if needle in t), 1)}"


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def _on_builder_inited(app) -> None:
    sys.path.insert(0, str(HERE))
    from csc_notebooks import notebook_jobs

    gen = Path(app.srcdir) / "generated"
    reuse = os.environ.get("CSC_DOCS_REUSE", "") not in ("", "0")
    results = gen / "_results"
    results.mkdir(parents=True, exist_ok=True)
    errata_json = gen / "errata.json"
    jobs = []
    if not (reuse and errata_json.exists()):
        errata_json.unlink(missing_ok=True)
        jobs.append(("errata", [sys.executable, "-c", _ERRATA_JOB, str(errata_json)],
                     errata_json))
    for src, dst in notebook_jobs(gen / "notebooks", reuse=reuse):
        res = results / (Path(src).stem + ".json")
        res.unlink(missing_ok=True)  # never read a previous run's verdict
        jobs.insert(1 if jobs and Path(src).name.startswith("01") else len(jobs),
                    (Path(src).name, [sys.executable, str(HERE / "csc_notebooks.py"), src, dst,
                                      str(res)], res))
    t0 = time.perf_counter()
    done = _run_jobs(jobs, app.config.csc_docs_workers)
    for name, _argv, res in jobs:
        d = done[name]
        if name == "errata":
            if d["rc"] != 0:
                log.error("derivations.framework.run_all() failed: %s", d["stderr"],
                          location=_where("derivations/framework.py", "def run_all"),
                          type="csc", subtype="errata")
            continue
        r = json.loads(res.read_text()) if res.exists() else {
            "error": d["stderr"] or f"exit {d['rc']}", "cell": None}
        if r["error"]:
            cell = "" if r.get("cell") is None else f":cell {r['cell']}"
            log.error("notebook failed in fast mode: %s", r["error"],
                      location=f"notebooks/{name}{cell}", type="csc", subtype="notebook")
        else:
            log.info("executed notebooks/%s in %.0f s", name, d["seconds"])
    if jobs:
        log.info("generated pages computed in %.0f s (%d workers)", time.perf_counter() - t0,
                 app.config.csc_docs_workers)
    rows = json.loads(errata_json.read_text()) if errata_json.exists() else []
    for r in rows:
        if r["check"] != "passed":
            log.error("errata row %s: a check failed", r["label"],
                      location=_where(r["derivation"], r["label"]), type="csc", subtype="errata")
    _CITED.clear()
    _CITED.update(r["function"] for r in rows)
    _write(gen / "errata.md", errata_page(rows))
    text, missing = tests_page(rows)
    for m in missing:
        log.error("the errata cite a test that does not exist: %s", m,
                  location=next(_where(r["derivation"], m.partition("::")[2])
                                for r in rows if r["test"] == m),
                  type="csc", subtype="errata")
    _write(gen / "tests.md", text)
    for r in rows:
        if not _importable(r["function"]):
            log.error("the errata cite a function that does not exist: %s", r["function"],
                      location=_where(r["derivation"], f'"{r["function"]}"'),
                      type="csc", subtype="errata")
    _write(gen / "cli_commands.md", cli_page())


def _skip_member(app, what, name, obj, skip, options):
    """Document a private function the errata cite (so that the row's link resolves); never
    a ``__main__`` module (importing it would run the command line)."""
    if name.endswith("__main__"):
        return True
    where = getattr(obj, "__module__", None)
    if what == "module" and callable(obj) and isinstance(where, str) and not where.startswith(
            ("csc_analysis", "derivations")):
        return True  # imported from a dependency (scipy's differential_evolution)
    full = f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', name)}"
    if skip and full in _CITED:
        return False
    return None


_LITERAL = re.compile(r"(``.*?``|`[^`]*`)")


def _escape_bars(app, what, name, obj, options, lines: list[str]) -> None:
    """Treat ``|`` in docstrings as a character: the docstrings write norms and absolute
    values as ``|x|``, which reStructuredText would read as a substitution. Literals, roles
    and ``.. math::`` blocks are left alone."""
    in_math, indent = False, 0
    for i, line in enumerate(lines):
        stripped = line.lstrip()
        if in_math:
            if stripped and len(line) - len(stripped) <= indent:
                in_math = False
            else:
                continue
        if stripped.startswith(".. math::"):
            in_math, indent = True, len(line) - len(stripped)
            continue
        if "|" in line:
            parts = _LITERAL.split(line)
            lines[i] = "".join(p if k % 2 else p.replace("|", "\\|")
                               for k, p in enumerate(parts))


def _canonical(target: str) -> str | None:
    """``module.name`` of the object ``target`` names through a re-export, if importable."""
    import importlib

    mod, _, attr = target.rpartition(".")
    try:
        obj = getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError, ValueError):
        return None
    where, qual = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    return f"{where}.{qual}" if where and qual else None


def _resolve_unqualified(app, env, node, contnode):
    """Resolve a Python reference by its unqualified or partly qualified name when exactly
    one documented object ends with it (preferring the referring module's package): the
    docstrings write ``:func:`evaluate_designs``` for
    :func:`csc_analysis.model.design.evaluate_designs`. No match, or several, stays an
    error (``-n``)."""
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip(".~")
    if not target:
        return None
    domain = env.get_domain("py")
    hits = [name for name in domain.objects if name == target or name.endswith("." + target)]
    if len(hits) > 1:
        here = node.get("py:module") or ""
        for depth in range(here.count(".") + 1, 0, -1):
            scope = ".".join(here.split(".")[:depth]) + "."
            near = [h for h in hits if h.startswith(scope)]
            if len(near) == 1:
                hits = near
                break
    if not hits:  # a re-export (csc_analysis.sweep.run_sweep): its defining module's name
        canonical = _canonical(node["reftarget"].lstrip(".~"))
        hits = [canonical] if canonical in domain.objects else []
    if len(hits) != 1:
        return None
    from sphinx.util.nodes import make_refnode

    obj = domain.objects[hits[0]]
    return make_refnode(app.builder, node["refdoc"], obj.docname, obj.node_id, contnode,
                        hits[0])


def _public_constants(modname: str, documented) -> list[str]:
    """Top-level assignments of ``modname`` named in UPPER_CASE or CapWords (constants and
    type aliases) that are not yet documented (``documented(name)``): autodoc leaves out a
    constant without a ``#:`` comment, and a typing alias whatever its docstring."""
    import importlib

    mod = importlib.import_module(modname)
    try:
        tree = ast.parse(Path(mod.__file__).read_text())
    except (OSError, TypeError, ValueError):
        return []
    names = []
    for node in tree.body:
        targets = (node.targets if isinstance(node, ast.Assign) else
                   [node.target] if isinstance(node, ast.AnnAssign) and node.value else [])
        flat = [e for t in targets for e in (t.elts if isinstance(t, ast.Tuple) else [t])]
        for t in flat:
            if (isinstance(t, ast.Name) and not t.id.startswith("_") and t.id[0].isupper()
                    and t.id not in names and not documented(t.id)
                    and not isinstance(getattr(mod, t.id, None), type)):
                names.append(t.id)
    return names


class ConstantsDirective(SphinxDirective):
    """``.. csc-constants:: module``: document the module's undocumented public constants
    (``py:data`` with their values and ``#:`` comments or docstrings), so that ``:data:``
    references to them resolve."""

    required_arguments = 1

    def run(self):
        from docutils.statemachine import StringList

        modname = self.arguments[0]
        objects = self.env.get_domain("py").objects
        names = _public_constants(modname, lambda n: f"{modname}.{n}" in objects)
        if not names:
            return []
        from sphinx.pycode import ModuleAnalyzer

        try:
            docs = ModuleAnalyzer.for_module(modname).find_attr_docs()
        except Exception:  # no source: no comments to show
            docs = {}
        mod = sys.modules[modname]
        lines = [".. rubric:: Constants", ""]
        for n in names:
            value = " ".join(repr(getattr(mod, n, None)).split())
            value = value if len(value) <= 90 else value[:87] + "..."
            lines += [f".. py:data:: {n}", "   :no-index-entry:", f"   :value: {value}", ""]
            lines += ["   " + line for line in docs.get(("", n), [])] + [""]
        node = nodes.container()
        self.state.nested_parse(StringList(lines, source=self.get_source_info()[0]),
                                self.content_offset, node)
        return node.children


def _signature(app, what, name, obj, options, signature, return_annotation):
    """A dataclass field's ``default_factory`` shows as ``<factory>``, which is no Python
    and makes Sphinx split the signature at every comma; show ``...`` instead."""
    if signature and "<factory>" in signature:
        return signature.replace("<factory>", "..."), return_annotation
    return None


def _copy_mathjax(app, exc) -> None:
    if exc is not None or app.builder.format != "html":
        return
    import importlib

    offline = importlib.import_module("sphinx-mathjax-offline")  # its module name has hyphens
    src = Path(offline.__file__).parent / "static" / "mathjax"
    dst = Path(app.outdir) / "_static" / "mathjax"
    if not (dst / "tex-svg.js").exists():
        shutil.copytree(src, dst, dirs_exist_ok=True)


_DOCSTRING_AT = re.compile(r"^(?P<path>.+\.py):docstring of (?P<name>[\w.]+):(?P<line>\d+)$")


@cache
def _docstring_line(path: str, name: str) -> int | None:
    """First line of the docstring of ``name`` (dotted, module first) in ``path``."""
    import importlib

    parts = name.split(".")
    for i in range(len(parts), 0, -1):  # the longest importable prefix is the module
        try:
            importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        qual = parts[i:]
        break
    else:
        return None
    try:
        node = ast.parse(Path(path).read_text())
    except (OSError, SyntaxError):
        return None
    for q in qual:
        node = next((n for n in getattr(node, "body", []) if getattr(n, "name", None) == q
                     and isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)),
                    None)
        if node is None:
            return None
    body = getattr(node, "body", [])
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        return body[0].lineno
    return None


class _DocstringLocation(logging_.Filter):
    """Warnings in a docstring also name the source line where that docstring starts:
    ``queues.py:147 (docstring of ...packet_loss, line 2)``, a location an editor opens."""

    def filter(self, record) -> bool:
        loc = getattr(record, "location", None)
        m = _DOCSTRING_AT.match(loc) if isinstance(loc, str) else None
        if m:
            start = _docstring_line(m["path"], m["name"])
            if start is not None:
                record.location = (f"{m['path']}:{start} (docstring of {m['name']}, "
                                   f"line {m['line']})")
        return True


def setup(app):
    for handler in logging_.getLogger("sphinx").handlers:  # after Sphinx's own translator
        handler.addFilter(_DocstringLocation())
    app.add_config_value("csc_docs_workers", 2, "env")
    app.connect("builder-inited", _on_builder_inited, priority=400)  # before autosummary
    app.add_directive("csc-constants", ConstantsDirective)
    app.connect("autodoc-skip-member", _skip_member)
    app.connect("autodoc-process-docstring", _escape_bars)
    app.connect("autodoc-process-signature", _signature)
    app.connect("missing-reference", _resolve_unqualified)
    app.connect("build-finished", _copy_mathjax)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
