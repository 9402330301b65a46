"""The study's verdicts on a point's record: stable as sampled, works, ICOV-like,
acceptable (a candidate for the smallest ratio), and the spec that defines them.

They apply to stored records, so changing the spec re-judges a study without recomputing it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Spec:
    """What "works as sampled" means (applied to stored records, so it is not cached).

    Attributes
    ----------
    settle_cycles : float
        Every segment of the Table I run (two reference steps, one load-current step) must
        settle within this many grid cycles (the paper: "within two cycles").
    disturbance_peak : float
        Largest voltage error after the load-current step, relative to the reference peak (the
        paper: "no appreciable change in the voltage").
    icov_mismatch : float
        Largest ``|K2 + K3| / max(|K2|, |K3|)`` below ``omega_i`` for the controller to be read
        as an ICOV loop at all; above it the ratio ``omega_i / omega_v`` describes no inner
        and outer loop.
    """

    settle_cycles: float = 2.0
    disturbance_peak: float = 0.05
    icov_mismatch: float = 0.5


def _number(record: dict, name: str) -> float:
    value = record.get(name)
    return (
        float(value) if isinstance(value, int | float) and not isinstance(value, bool) else math.nan
    )


def stable_as_sampled(record: dict) -> bool:
    """Synthesized, continuous loop not unstable, discrete loop with the delay stable."""
    return (
        record.get("status") == "ok"
        and record.get("continuous_stable") is not False
        and record.get("discrete_stable") is True
    )


def works(record: dict, spec: Spec = Spec()) -> bool:
    """Stable as sampled and the simulated run meets the tracking and disturbance spec."""
    if not stable_as_sampled(record) or not record.get("simulated"):
        return False
    if record.get("trip_reason"):
        return False
    limits = (
        (_number(record, "tracking_settling_cycles"), spec.settle_cycles),
        (_number(record, "disturbance_settling_cycles"), spec.settle_cycles),
        (_number(record, "disturbance_peak_relative"), spec.disturbance_peak),
    )
    return all(math.isfinite(value) and value <= limit for value, limit in limits)


def icov_like(record: dict, spec: Spec = Spec()) -> bool:
    """The controller reads as an ICOV loop (finite ratio, K2 ~ -K3 within the spec)."""
    mismatch = _number(record, "k2_k3_mismatch_below_omega_i")
    ratio = _number(record, "bandwidth_ratio")
    return math.isfinite(ratio) and ratio > 0 and mismatch <= spec.icov_mismatch


def acceptable(record: dict, spec: Spec = Spec()) -> bool:
    """Works as sampled and has an ICOV reading: a candidate for the smallest ratio."""
    return works(record, spec) and icov_like(record, spec)


def works_over_set(record: dict, spec: Spec = Spec()) -> bool:
    """Works as sampled at nominal, and no point of the controller's operating set
    (default: L_i, C +-20 %, L_g +-50 %, open circuit to 5 ohm, one sample of delay) makes the
    sampled loop unstable: :func:`hinf_controller.robust_stability.set_gridding`'s spectral
    radius at the centre, the vertices, the axis points and 48 seeded Monte Carlo points stays
    below 1. A cheap necessary condition (the search side of the margin bracket), not the mu
    certificate; a record without the check (an older cache) does not pass."""
    radius = _number(record, "set_max_spectral_radius")
    return works(record, spec) and math.isfinite(radius) and radius < 1.0


def acceptable_over_set(record: dict, spec: Spec = Spec()) -> bool:
    """:func:`acceptable` with :func:`works_over_set` for :func:`works`."""
    return works_over_set(record, spec) and icov_like(record, spec)
