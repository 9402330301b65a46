"""What a robustness margin bracket says: the verdict over the set, and a crossed bracket.

Plain arithmetic on the bracket ``[margin_lower, margin_upper]`` of
:func:`hinf_controller.robust_stability.analyze_robustness`, apart from it so that a process
that only renders a stored analysis (the scenario node writing a report) loads no
python-control.
"""

from __future__ import annotations

import math

__all__ = ["bracket_note", "set_verdict"]


def set_verdict(margin_lower: float | None, margin_upper: float | None) -> str:
    """Robustly stable over the set? From a margin bracket: ``yes``, ``no`` or ``undecided``.

    ``no`` when a destabilizing point was found inside it (``margin_upper < 1``), ``yes`` when
    the certified lower bound reaches the set (``margin_lower >= 1``), ``undecided`` otherwise
    (the bracket straddles 1, or no bound is known). A destabilizing point decides first: it is
    found on the ZOH-sampled plant the stack runs, while the lower bound certifies the Radau
    model of it (:func:`bracket_note`), so where the two cross the point is the fact.

    Examples
    --------
    >>> set_verdict(1.2, None), set_verdict(0.17, 0.34), set_verdict(0.13, 1.8)
    ('yes', 'no', 'undecided')
    >>> set_verdict(1.004, 0.998)  # crossed: the destabilizing point decides
    'no'
    """
    if margin_upper is not None and margin_upper < 1.0:
        return "no"
    if margin_lower is not None and math.isfinite(margin_lower) and margin_lower >= 1.0:
        return "yes"
    return "undecided"


def bracket_note(
    margin_lower: float | None, margin_upper: float | None, model_difference: float | None = None
) -> str | None:
    """A sentence for a margin bracket whose lower bound is above its upper bound, else None.

    The lower bound is the real-mu certificate of the plant's LFT, a 3-stage Radau IIA step of
    the sampled plant; the upper bound a destabilizing point of the ZOH-sampled plant the stack
    runs. The two models differ by up to `model_difference` (relative, the analysis's
    ``lft_model``), so the bounds can cross by about that much; the ZOH plant's margin is then
    at most the upper bound.

    Examples
    --------
    >>> bracket_note(0.17, 0.34) is None
    True
    >>> bracket_note(0.4802, 0.4774, 0.024)[:40]
    'the bracket is crossed: the lower bound '
    """
    if margin_lower is None or margin_upper is None or not margin_lower > margin_upper:
        return None
    gap = margin_lower / margin_upper - 1.0
    models = (
        f" (they differ by up to {100 * model_difference:.2g} % here)"
        if model_difference is not None and math.isfinite(model_difference)
        else ""
    )
    return (
        f"the bracket is crossed: the lower bound {margin_lower:.4g} is {100 * gap:.2g} % above "
        f"the destabilizing point found at {margin_upper:.4g}. The lower bound certifies the "
        f"Radau model of the sampled plant, the point is on the ZOH plant the stack runs"
        f"{models}: on that plant the margin is at most {margin_upper:.4g}"
    )
