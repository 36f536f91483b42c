"""Success-rate statistics."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

__all__ = ["PairedComparison", "SuccessRate", "wilson_interval"]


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


@dataclass(frozen=True)
class PairedComparison:
    """Two policies on the same seeded episodes: the episodes only one of them solved, and the exact McNemar test.

    Seeded evaluation gives both policies the same initial states, so the episodes pair up; the test looks only at
    the discordant pairs (``only_a`` + ``only_b``) and asks whether they split unevenly more than chance (a
    two-sided exact binomial test at 1/2). Two rates inside each other's intervals can still differ significantly
    this way, and two apart can fail to.
    """

    only_a: int
    only_b: int
    p_value: float

    @classmethod
    def from_outcomes(cls, outcomes_a: list[bool], outcomes_b: list[bool]) -> "PairedComparison":
        """Args: outcomes_a, outcomes_b: success per episode, in the same (seed) order and of equal length."""
        if len(outcomes_a) != len(outcomes_b):
            raise ValueError(f"outcomes_a and outcomes_b must pair up, got {len(outcomes_a)} and {len(outcomes_b)} episodes")
        only_a = sum(bool(a) and not bool(b) for a, b in zip(outcomes_a, outcomes_b))
        only_b = sum(bool(b) and not bool(a) for a, b in zip(outcomes_a, outcomes_b))
        if only_a + only_b == 0:
            return cls(0, 0, 1.0)
        from scipy.stats import binomtest

        return cls(only_a, only_b, float(binomtest(only_a, only_a + only_b, 0.5).pvalue))

    def __str__(self) -> str:
        return f"{self.only_a} against {self.only_b} episodes solved by one only, exact McNemar p = {self.p_value:.2g}"
