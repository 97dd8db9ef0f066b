"""Sphinx configuration of the rendezvous docs (``make docs``: warnings are errors).

MyST Markdown pages and the executed tutorial notebook (myst-nb), the Furo theme, the
CLI reference from the argparse parser (sphinx-argparse), the API reference from the
docstrings (autodoc, Google style through napoleon), and the scenario field reference
generated from the schema the validator reads (``_ext/fields.py``). Nothing is fetched
at build time or by the built pages: no intersphinx, no MathJax (formulas are Unicode),
no web fonts.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent / "_ext"))
os.environ.setdefault("MUJOCO_GL", "egl")

import rendezvous  # noqa: E402

project = "rendezvous"
author = "rendezvous developers"
copyright = "2026, rendezvous developers"
release = version = rendezvous.__version__

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinxarg.ext",
    "fields",
]
source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "**.ipynb_checkpoints", "jupyter_execute"]
myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3
smartquotes = False  # keep --flags and "quotes" as typed (no en dashes in the CLI reference)

# the tutorial runs as the docs are built (a few minutes on 2 cores); RENDEZVOUS_DOCS_EXECUTE=off
# builds the pages without running it (outputs then missing)
nb_execution_mode = os.environ.get("RENDEZVOUS_DOCS_EXECUTE", "force")
nb_execution_timeout = 900
nb_execution_raise_on_error = True
nb_merge_streams = True

autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False,
                           "ignore-module-all": True}  # each object once, where it is defined
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_inherit_docstrings = False  # third-party docstrings (Gymnasium's) are not ours to render
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_ivar = True  # a dataclass's Attributes: section and its fields are one object each

html_theme = "furo"
html_title = f"rendezvous {release}"
html_static_path: list[str] = []
html_show_sourcelink = False
html_copy_source = False
html_last_updated_fmt = None

nitpicky = False
# "more than one target found": the names of napoleon's :ivar: fields (a dataclass's
# attributes) resolve against every class with an attribute of that name; harmless
suppress_warnings: list[str] = ["ref.python"]


def _plain_bars(app, what, name, obj, options, lines):
    """The docstrings write norms and absolute values as plain text (``|p_i - p*|``),
    which reStructuredText reads as substitutions: escape the bars outside literals."""
    for i, line in enumerate(lines):
        if "|" not in line or line.lstrip().startswith(("|", "+")):
            continue
        parts = line.split("``")
        parts[::2] = [p.replace("|", "\\|") for p in parts[::2]]
        lines[i] = "``".join(parts)


def setup(app):
    app.connect("autodoc-process-docstring", _plain_bars)
