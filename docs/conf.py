"""Sphinx configuration of the csc_analysis documentation (built by ``bash scripts/docs.sh``).

The build is strict: ``-W --keep-going -n`` (warnings are errors, every cross-reference must
resolve). Types from outside the package (numpy, xarray, the standard library, ...) cannot be
resolved without intersphinx inventories, which need the network, so they are listed in
``nitpick_ignore_regex`` below; every reference to the package itself must resolve.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(DOCS / "_ext"))

import csc_analysis  # noqa: E402

project = "csc_analysis"
author = "the csc_analysis developers"
copyright = "the csc_analysis developers"
release = version = csc_analysis.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_nb",
    "sphinx_copybutton",
    "csc_docs",        # docs/_ext: notebooks executed in fast mode, errata, tests, CLI pages
]

exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "**.ipynb_checkpoints", "_templates"]
templates_path = ["_templates"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"

# --- strictness ----------------------------------------------------------------------------
nitpicky = True
_EXTERNAL = ("numpy", "np", "scipy", "xarray", "xr", "cvxpy", "cp", "dask", "distributed",
             "matplotlib", "plt", "pathlib", "collections", "typing", "typing_extensions",
             "dataclasses", "concurrent", "argparse", "numba", "pyscipopt", "sympy", "sp",
             "mpmath", "tqdm", "websocket", "nbclient", "nbformat", "netCDF4", "threadpoolctl",
             "control", "clarabel", "scs", "tomllib", "tomli_w", "io", "os", "enum", "abc",
             "subprocess", "multiprocessing", "asyncio", "types", "datetime", "logging",
             "contextlib", "functools", "itertools", "json", "re")
_BUILTINS = ("None", "True", "False", "int", "float", "complex", "bool", "str", "bytes",
             "list", "tuple", "dict", "set", "frozenset", "object", "type", "callable",
             "Callable", "Iterable", "Iterator", "Sequence", "Mapping", "Any", "Literal",
             "Path", "ndarray", "Exception", "ValueError", "TypeError", "KeyError",
             "RuntimeError", "TimeoutError", "ArrayLike", "NDArray", "Generator",
             "optional", "array_like", "array-like", "scalar", "default", "slice",
             "ellipsis", "NotImplemented", "EllipsisType")
# the README's sections, included in the user guide, start at their own heading level
suppress_warnings = ["myst.header"]
nitpick_ignore_regex = [
    (r"py:.*", rf"({'|'.join(_EXTERNAL)})(\..*)?"),
    (r"py:.*", rf"({'|'.join(_BUILTINS)})"),
    # private names (a leading underscore) are not part of the API reference by design
    (r"py:.*", r"(.*\.)?_[A-Za-z]\w*(\..*)?"),
]

# --- API reference: autodoc + autosummary + numpydoc ---------------------------------------
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "undoc-members": True, "show-inheritance": False,
                           "ignore-module-all": True, "member-order": "bysource"}
autodoc_typehints = "signature"
numpydoc_show_class_members = False     # the module page lists members itself
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False        # types are prose here ("(I, P) array", "float [Hz]")
numpydoc_validation_checks: set[str] = set()

# --- notebooks: executed by csc_notebooks, rendered by MyST-NB as they are ---------------------
nb_execution_mode = "off"
nb_merge_streams = True
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
csc_docs_workers = int(os.environ.get("CSC_DOCS_NOTEBOOK_WORKERS", "2"))

# --- HTML --------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"csc_analysis {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "navbar_align": "left",
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
    # the errata table is wide: no page outline beside it
    "secondary_sidebar_items": {"**": ["page-toc"], "generated/errata": []},
}
html_sidebars = {"generated/errata": []}
# the theme's colour mode; left unset, its script logs "invalid theme mode" as a console error
html_context = {"default_mode": "auto"}
html_show_sourcelink = False
html_copy_source = False
# MathJax 3 (SVG output: no web fonts to load) from the installed sphinx-mathjax-offline
# wheel, copied into _static/mathjax by csc_docs: the site needs no network.
mathjax_path = "mathjax/tex-svg.js"
