"""Sphinx configuration for geotok (built with -W: every warning is an error)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples" / "raven"))
os.environ.setdefault("MUJOCO_GL", "egl")

project = "geotok"
author = "geotok developers"
copyright = "2026, geotok developers"
release = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx.ext.doctest",
]
autosummary_generate = False
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "description"
autodoc_member_order = "bysource"
napoleon_google_docstring = True
napoleon_numpy_docstring = True
# no intersphinx: the build machines have no network
nitpicky = False

html_theme = "furo"
html_title = "geotok"
html_static_path = ["_static"]
templates_path = []
exclude_patterns = ["_build"]
