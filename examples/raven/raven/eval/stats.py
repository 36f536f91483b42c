"""Success-rate statistics."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

__all__ = ["SuccessRate", "wilson_interval"]


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (well behaved at 0 and 1 successes, unlike the normal one).

    Args:
        successes: number of successful episodes.
        trials: number of episodes (> 0).
        confidence: two-sided confidence level; 0.95 gives z = 1.96.

    Returns:
        ``(low, high)`` in [0, 1].
    """
    if trials <= 0:
        raise ValueError(f"trials must be positive, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in [0, trials={trials}], got {successes}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    from statistics import NormalDist

    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    # exact at the ends (rounding would leave a low bound of 1e-17 above a rate of 0)
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


@dataclass(frozen=True)
class SuccessRate:
    """A success rate with its Wilson confidence interval."""

    successes: int
    trials: int
    low: float
    high: float
    confidence: float = 0.95

    @classmethod
    def from_outcomes(cls, outcomes: list[bool], confidence: float = 0.95) -> "SuccessRate":
        successes = int(sum(bool(o) for o in outcomes))
        low, high = wilson_interval(successes, len(outcomes), confidence)
        return cls(successes, len(outcomes), low, high, confidence)

    @property
    def rate(self) -> float:
        return self.successes / self.trials

    def __str__(self) -> str:
        return f"{100 * self.rate:.0f}% [{100 * self.low:.0f}, {100 * self.high:.0f}] ({self.successes}/{self.trials})"

    def to_dict(self) -> dict:
        return {**asdict(self), "rate": self.rate}
