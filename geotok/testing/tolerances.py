"""Default tolerances of the equivariance checks, per dtype (the one place they are defined).

A comparison of an output leaf ``y`` against its expected value ``y_ref`` passes when::

    max |y - y_ref| <= atol + rtol * scale,   scale = max |y_ref|

so ``rtol`` is relative to the *scale of the output leaf*, not elementwise (entries that are
zero by symmetry would otherwise need exact cancellation).

======================  ========  ========
dtype                   atol      rtol
======================  ========  ========
float64                 1e-9      1e-9
float32                 1e-5      1e-4
float16 / bfloat16      1e-2      1e-2
======================  ========  ========
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Tolerance", "default_tolerance", "TOLERANCES"]


@dataclass(frozen=True)
class Tolerance:
    """An absolute and a scale-relative tolerance: ``|err| <= atol + rtol * scale``."""

    atol: float
    rtol: float

    def bound(self, scale: float) -> float:
        """The allowed maximum absolute error for an output of magnitude ``scale``."""
        return self.atol + self.rtol * scale


TOLERANCES: dict[torch.dtype, Tolerance] = {
    torch.float64: Tolerance(atol=1e-9, rtol=1e-9),
    torch.float32: Tolerance(atol=1e-5, rtol=1e-4),
    torch.float16: Tolerance(atol=1e-2, rtol=1e-2),
    torch.bfloat16: Tolerance(atol=1e-2, rtol=1e-2),
}


def default_tolerance(dtype: torch.dtype, atol: float | None = None, rtol: float | None = None) -> Tolerance:
    """The default :class:`Tolerance` for ``dtype``, with ``atol``/``rtol`` overriding it when given.

    Args:
        dtype: the dtype of the output being compared (non-floating dtypes, e.g. bool masks, get
            an exact comparison: ``atol = rtol = 0``).
        atol: explicit absolute tolerance (or ``None`` for the default).
        rtol: explicit scale-relative tolerance (or ``None`` for the default).
    """
    if dtype.is_floating_point:
        base = TOLERANCES.get(dtype, TOLERANCES[torch.float32])
    else:
        base = Tolerance(0.0, 0.0)
    return Tolerance(
        atol=base.atol if atol is None else float(atol),
        rtol=base.rtol if rtol is None else float(rtol),
    )
