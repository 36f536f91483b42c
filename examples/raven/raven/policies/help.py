"""``train.py --policy NAME --help``: every field of the policy's configuration sections, with the preset's
value as its default and its doc line, generated from the dataclasses by `tyro <https://brentyi.github.io/tyro/>`_.

The help shows tyro's spelling (``--model.backbone_widths INT [INT ...]``, ``--train.ema {True,False}``); the
override parser (:func:`raven.config.apply_overrides`) accepts it beside today's ``section.field=value`` and
comma-separated lists.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os

from raven.policies.registry import get_policy

__all__ = ["config_help"]


def config_help(policy: str, preset_name: str = "cpu-small", prog: str = "train.py", width: int = 100) -> str:
    """The options of ``policy`` under preset ``preset_name`` as help text (one block per section)."""
    import tyro

    from raven.config import preset

    spec = get_policy(policy)
    cfg = preset(preset_name, policy=spec.name)
    fields = []
    for name in spec.sections:
        value = cfg.section(name)
        fields.append((name, type(value), dataclasses.field(default_factory=lambda v=value: v)))
    args_cls = dataclasses.make_dataclass(f"{spec.section.title().replace('_', '')}Options", fields)
    args_cls.__doc__ = f"{spec.name} ({preset_name} preset): {spec.summary}"
    out = io.StringIO()
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(width)
    try:
        with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
            tyro.cli(args_cls, args=["--help"], prog=prog, use_underscores=True,
                     config=(tyro.conf.FlagConversionOff,))
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    # tyro's own usage line and its -h block: train.py has its own
    lines = [line.rstrip() for line in out.getvalue().splitlines()]
    if lines and lines[0].startswith("usage:"):
        lines = lines[1:]
    start = next((i for i, line in enumerate(lines) if line.strip() == "options"), None)
    if start is not None and start + 2 < len(lines) and "--help" in lines[start + 2]:
        del lines[start:start + 4]
    return "\n".join(lines).strip("\n") + "\n"
