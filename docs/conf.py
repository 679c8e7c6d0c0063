"""Sphinx configuration of flexsync's documentation site.

Build: ``pip install ".[docs]" && sphinx-build -W -b html docs docs/_build/html``.
The tutorials (``tutorials/*.md``, MyST notebooks) are executed on every build; the
scenario-file reference is generated from the JSON Schema (``flexsync schema``).

Why Sphinx rather than MkDocs: autodoc with napoleon reads flexsync's NumPy-style
docstrings as they are written, myst-nb executes the tutorials and renders the guides'
Markdown unchanged, and the PyData theme is the one NumPy, SciPy and xarray users
already know.
"""

from __future__ import annotations

import sys
from pathlib import Path

import flexsync

sys.path.insert(0, str(Path(__file__).parent))
from schema_page import write_schema_page  # noqa: E402

project = "flexsync"
author = "the flexsync developers"
copyright = "2026, the flexsync developers"
version = release = flexsync.__version__

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}
exclude_patterns = ["_build", "jupyter_execute", "**.ipynb_checkpoints", "schema_page.py"]
templates_path = ["_templates"]

myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
nb_execution_mode = "force"
nb_execution_timeout = 900
nb_execution_raise_on_error = True
nb_merge_streams = True

autosummary_generate = True
autosummary_imported_members = True  # the packages re-export their modules' names
autosummary_ignore_module_all = False  # ... as their __all__ lists them
autodoc_default_options = {"members": True}
autodoc_typehints = "none"  # the NumPy-style docstrings give types and units
autodoc_member_order = "bysource"
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_ivar = True  # dataclass fields once, not as attributes and members again
napoleon_use_rtype = False

html_theme = "pydata_sphinx_theme"
html_title = f"flexsync {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
}
html_static_path: list[str] = []


def setup(app):
    app.connect("builder-inited", lambda app: write_schema_page(Path(app.srcdir)))
