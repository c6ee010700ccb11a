"""Rates with confidence intervals, and the risk ratio against flying with no avoidance."""

from __future__ import annotations

import math

from scipy.stats import binomtest, norm

__all__ = ["CONFIDENCE", "rate", "risk_ratio"]

#: Two-sided confidence level of every interval reported.
CONFIDENCE = 0.95


def rate(events: int, trials: int) -> dict[str, object]:
    """``events`` of ``trials`` with its Wilson score interval (scipy); no trials: no rate."""
    if trials == 0:
        return {"events": 0, "trials": 0, "rate": None, "ci95": None}
    ci = binomtest(events, trials).proportion_ci(confidence_level=CONFIDENCE, method="wilson")
    return {"events": events, "trials": trials, "rate": events / trials,
            "ci95": [float(ci.low), float(ci.high)]}


def risk_ratio(events: int, reference: int, trials: int) -> dict[str, object]:
    """P(event with the method) / P(event with no avoidance) over the same ``trials``
    encounters, with the Katz log interval (a 0.5 added to each count when one is zero).

    The two rates come from the same encounters flown two ways, so they are positively
    correlated; the Katz interval treats them as independent samples and is then wider than
    the paired one: conservative."""
    if trials == 0 or reference == 0:
        return {"value": None, "ci95": None,
                "why": "no event without avoidance: the ratio is undefined"}
    value = events / reference
    a, b = float(events), float(reference)
    if events == 0:
        a, b = a + 0.5, b + 0.5
    n = float(trials) + (0.5 if events == 0 else 0.0)
    se = math.sqrt(max(1.0 / a - 1.0 / n + 1.0 / b - 1.0 / n, 0.0))
    z = float(norm.ppf(0.5 + CONFIDENCE / 2))
    centre = math.log(a / b)
    return {"value": value, "ci95": [math.exp(centre - z * se), math.exp(centre + z * se)],
            "method": "Katz log" + (" (0.5 added, no event with the method)" if events == 0 else "")}
