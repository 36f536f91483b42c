"""``load_script(name)``: ``examples/raven/<name>.py`` loaded as a fresh module, so a test calls a script's
``parse_args`` or ``main`` the way its command line does. Imported as a sibling module
(``from example_scripts import load_script``), like ``tiny_models.py``.

Scripts that define dataclasses at module level (``experiment.py``) need a registered module: import those by
name instead (``import experiment``; ``examples/raven`` is on the tests' path).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[2]


def load_script(name: str) -> ModuleType:
    """``examples/raven/<name>.py`` (e.g. ``"eval"``, ``"deploy"``) as a new module object."""
    spec = importlib.util.spec_from_file_location(f"raven_script_{name}", ROOT / "examples" / "raven" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
