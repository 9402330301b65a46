"""The study's points: the weights as parameters, a point's configuration and cache identity."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

from hinf_controller.config import ControllerConfig

DEFAULT_EXPERIMENT = "grid_forming_case_iv"
METHODS = ("continuous", "discrete", "classical")
#: Consecutive points of a sweep line that form one task; seeds pass along a chunk, so the
#: results do not depend on how many workers there are.
CHUNK_SIZE = 6


# ---------------------------------------------------------------------------------------------
# Weights as parameters
# ---------------------------------------------------------------------------------------------

WS_SHAPE = (
    "(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)*(s^2+2*w_lc*s+w_lc^2)/(s^2+20*w_lc*s+w_lc^2)"
)


@dataclass(frozen=True)
class WeightParameters:
    """The grid-forming weights of Table II case IV as numbers a sweep can move.

    ``Ws = ws_gain / (s/ws_corner + 1) * R(w_r) * LC factor`` (its crossover moves with
    ``ws_gain * ws_corner``), ``Wu = wu_gain (s/wu_corner + 1) / (s/wu_pole + 1)``,
    ``Wd = 1 / (s/wd_pole + 1)``. ``ws_lc_factor=False`` drops the LC factor of ``Ws``.

    Examples
    --------
    >>> WeightParameters(wd_pole=10.0).texts()["disturbance_weight"]
    '1/(s/10.0+1)'
    """

    ws_gain: float = 50.0
    ws_corner: float = 1e3
    ws_lc_factor: bool = True
    wu_gain: float = 0.01
    wu_corner: float = 100.0
    wu_pole: float = 1e6
    wd_pole: float = 3147.0

    def texts(self) -> dict[str, str]:
        """The weights as :class:`ControllerConfig` fields."""
        shape = WS_SHAPE if self.ws_lc_factor else WS_SHAPE.split(")*(s^2+2*w_lc")[0] + ")"
        return {
            "sensitivity_weight": f"{self.ws_gain!r}/(s/{self.ws_corner!r}+1)*{shape}",
            "control_weight": (f"{self.wu_gain!r}*(s/{self.wu_corner!r}+1)/(s/{self.wu_pole!r}+1)"),
            "disturbance_weight": f"1/(s/{self.wd_pole!r}+1)",
        }


#: The sweep parameters: name -> (WeightParameters field, label for figures).
PARAMETERS = {
    "wd_pole": ("wd_pole", "pole of Wd (rad/s)"),
    "wu_gain": ("wu_gain", "gain of Wu"),
    "wu_corner": ("wu_corner", "corner of Wu (rad/s)"),
    "ws_gain": ("ws_gain", "gain of Ws (crossover ~ gain x 1e3 rad/s)"),
}


def make_point(
    parameter: str,
    value: float,
    method: str = "continuous",
    *,
    line: str = "",
    formulation: str = "physical",
    weights: WeightParameters | None = None,
    simulate_run: bool = True,
    experiment: str = DEFAULT_EXPERIMENT,
    config_changes: dict | None = None,
    options: dict | None = None,
) -> dict:
    """One study point: a full controller configuration and how to design and check it.

    Parameters
    ----------
    parameter : str
        A key of :data:`PARAMETERS` (a weight parameter), or for ``method="classical"``
        ``"icov_ratio_at_omega_v"`` / ``"icov_ratio_at_omega_i"`` (``value`` is the ratio).
    value : float
    method : str
        ``continuous`` (verified continuous synthesis, discretized afterwards), ``discrete``
        (:mod:`hinf_controller.discrete_synthesis`) or ``classical`` (the ICOV law).
    line : str
        Name of the sweep line it belongs to (not part of the cache key).
    formulation, weights, config_changes
        The configuration around the swept value.
    simulate_run : bool
        Also run the Table I experiment.
    options : dict, optional
        Method options that are not configuration fields (classical: ``resonant_bandwidth``,
        the width ``w_c`` of the outer PR term, rad/s).

    Returns
    -------
    dict
        JSON-safe; ``config`` is the full :meth:`ControllerConfig.as_dict`.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    value = float(value)
    changes = dict(config_changes or {})
    if method == "classical":
        base = ControllerConfig(law="icov")
        if parameter == "icov_ratio_at_omega_v":
            changes.setdefault("icov_omega_i", value * base.icov_omega_v)
        elif parameter == "icov_ratio_at_omega_i":
            changes.setdefault("icov_omega_v", base.icov_omega_i / value)
        else:
            raise ValueError(f"unknown classical parameter {parameter!r}")
        config = base.replace(formulation=formulation, **changes)
    else:
        if parameter not in PARAMETERS:
            raise ValueError(f"unknown parameter {parameter!r}; known: {', '.join(PARAMETERS)}")
        weights = replace(weights or WeightParameters(), **{PARAMETERS[parameter][0]: value})
        config = ControllerConfig(formulation=formulation).replace(**{**weights.texts(), **changes})
    point = {
        "line": line,
        "parameter": parameter,
        "value": value,
        "method": method,
        "config": config.as_dict(),
        "simulate": bool(simulate_run),
        "experiment": experiment,
    }
    if method != "classical":
        point["weights"] = asdict(weights)
    if options:
        point["options"] = dict(options)
    return point


def cache_identity(point: dict) -> dict:
    """What a point's result depends on (its cache key is the hash of this)."""
    identity = {k: point[k] for k in ("method", "config", "simulate", "experiment")}
    # gamma_search_start came to the configuration after the stored keys; at its default (a
    # study point's start is its neighbour's gamma, passed apart) it is left out, so those
    # keys stay valid.
    config = dict(identity["config"])
    if not config.get("gamma_search_start"):
        config.pop("gamma_search_start", None)
    identity["config"] = config
    if point.get("options"):
        identity["options"] = point["options"]
    return identity


def point_like(template: dict, value: float, line: str | None = None) -> dict:
    """A point like ``template`` with its swept parameter set to ``value``."""
    config = template["config"]
    common = {
        "line": template["line"] if line is None else line,
        "formulation": config["formulation"],
        "simulate_run": template["simulate"],
        "experiment": template["experiment"],
        "options": template.get("options"),
    }
    parameter = template["parameter"]
    if template["method"] == "classical":
        if parameter == "icov_ratio_at_omega_v":
            omega_v = config["icov_omega_v"]
            changes = {"icov_omega_v": omega_v, "icov_omega_i": value * omega_v}
        else:
            omega_i = config["icov_omega_i"]
            changes = {"icov_omega_i": omega_i, "icov_omega_v": omega_i / value}
        return make_point(parameter, value, "classical", config_changes=changes, **common)
    return make_point(
        parameter, value, template["method"], weights=template_weights(template), **common
    )


def template_weights(point: dict) -> WeightParameters:
    """The :class:`WeightParameters` a weight-sweep point was made from."""
    return WeightParameters(**point["weights"])
