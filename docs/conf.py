"""Sphinx configuration of the recon-env documentation site (``make docs``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(DOCS / "_ext"))

import recon_env  # noqa: E402

project = "recon-env"
author = "the recon-env authors"
copyright = "the recon-env authors, MIT licence"
release = version = recon_env.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "recon_docs",
]

# Docstrings: reStructuredText with numpydoc sections ("Parameters" over a dashed line),
# turned into field lists by napoleon (numpy style only: "Args:" in prose stays prose);
# recon_docs reads "name: description" entries as numpydoc means them and shows a block that
# is still not valid reST as written.
napoleon_numpy_docstring = True
napoleon_google_docstring = False

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "_generated/**/*.md", "results/example/*.md", "README.md"]
templates_path = ["_templates"]

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist", "attrs_inline"]
myst_heading_anchors = 3
myst_dmath_double_inline = True

# Autodoc: every module's own members (the package __all__ re-exports would otherwise be
# documented twice, and cross-references to them would be ambiguous).
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {
    "members": True,
    "undoc-members": True,
    "show-inheritance": True,
    "ignore-module-all": True,
}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_preserve_defaults = True
autodoc_mock_imports: list[str] = []
# Type hints name third-party classes (numpy, gymnasium, torch, ray ...) that have no page here;
# the site does not link out of the repository, so those references stay plain text.
nitpicky = False
suppress_warnings = ["myst.header"]

# Math: MathJax 3, served from the built site (copied from the pinned django-static-mathjax
# wheel by recon_docs), so pages render without network access.
mathjax_path = "mathjax/tex-chtml.js"
mathjax3_config = {"tex": {"tags": "none"}}

html_theme = "furo"
html_title = f"recon-env {release}"
html_static_path: list[str] = []
html_show_sourcelink = False
html_theme_options = {"navigation_with_keys": True}
html_last_updated_fmt = None

# Tutorials and generated figures: scripts run during the build write into docs/_generated.
recon_docs_generated = str(DOCS / "_generated")
recon_docs_run_timeout = int(os.environ.get("RECON_DOCS_TIMEOUT", "300"))
# Inherited docstrings of third-party bases (RLlib, SB3, Gymnasium) use their own Sphinx
# extensions; document only what this project writes.
autodoc_inherit_docstrings = False

# ``recon_env.__main__`` and ``recon_env.envs.benchmarl.__main__`` run a CLI when imported;
# autosummary's recursive scan imports every submodule, so they get stand-in modules here (the
# CLIs are documented by recon_env.cli and recon_env.envs.benchmarl).
for _main in ("recon_env.__main__", "recon_env.envs.benchmarl.__main__"):
    sys.modules.setdefault(_main, type(sys)(_main))

# The API pages are generated afresh at every build, so a module that was moved or removed
# leaves no stale page behind.
import shutil  # noqa: E402

shutil.rmtree(DOCS / "_api", ignore_errors=True)
