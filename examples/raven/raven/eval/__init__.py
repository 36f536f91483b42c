"""Closed-loop evaluation: seeded rollouts, success rates with confidence intervals, videos."""
