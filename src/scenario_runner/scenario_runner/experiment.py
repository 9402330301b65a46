"""Experiment files: a plant, a controller and a timeline of steps, in YAML.

An experiment file has the sections ``plant`` (``kind``, ``formulation``, ``parameters``),
``controller`` (any :class:`hinf_controller.config.ControllerConfig` field but the plant ones),
``protection`` (over-current and over-voltage limits), ``timeline`` (``end_time`` and the
``events``: time, signal, amplitude, optional ``frequency_hz``) and ``metrics`` (which reference
and output to compare, and the settling tolerance). The paper's runs ship with the package, in
``scenario_runner/experiments``; a path to any other file works as well.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from hinf_controller.config import ConfigError, ControllerConfig
from inverter_plant.exogenous import Timeline
from inverter_plant.implementation import PlantImplementation
from inverter_plant.protection import ProtectionLimits

EXPERIMENTS_DIR = Path(__file__).resolve().parent / "experiments"
DEFAULT_EXPERIMENT = "grid_forming_case_iv"
SECTIONS = ("name", "description", "plant", "controller", "protection", "timeline", "metrics")
PLANT_KEYS = ("kind", "formulation", "parameters", *PlantImplementation.__dataclass_fields__)


class ExperimentError(ValueError):
    """An experiment file that cannot be used, naming the file, the section and the reason."""


@dataclass(frozen=True)
class Experiment:
    """A validated experiment.

    Attributes
    ----------
    name, description : str
    controller : ControllerConfig
        Including the plant it is designed for and runs against.
    protection : ProtectionLimits
    implementation : PlantImplementation
        Averaged or switched model of the inverter the run simulates.
    timeline : Timeline
        At the plant's control rate.
    reference, output : str
        Exogenous input and plant output the metrics compare.
    frequency_hz : float
        Frequency of the reference (0: DC).
    tolerance : float
        Settling band, relative to the reference.
    source : dict
        The file's content, for the report.
    """

    name: str
    description: str
    controller: ControllerConfig
    protection: ProtectionLimits
    implementation: PlantImplementation
    timeline: Timeline
    reference: str
    output: str
    frequency_hz: float
    tolerance: float
    source: dict

    @property
    def sample_time(self) -> float:
        """Control period, s."""
        return self.timeline.sample_time

    def boundaries(self) -> list[tuple[float, str]]:
        """Start time and description of each segment between steps."""
        starts: dict[int, list[str]] = {}
        for step in self.timeline.steps:
            label = f"{step.signal} = {step.amplitude:g}"
            starts.setdefault(step.sample, []).append(label)
        return [(k * self.sample_time, ", ".join(v)) for k, v in sorted(starts.items())]

    def with_controller(self, **changes) -> Experiment:
        """The same run with some controller settings changed (validated)."""
        return Experiment(**{**self.__dict__, "controller": self.controller.replace(**changes)})

    def with_implementation(self, **changes) -> Experiment:
        """The same run on another implementation of the plant (averaged or switched)."""
        implementation = PlantImplementation.from_mapping(
            {**self.implementation.as_dict(), **changes}
        )
        return Experiment(**{**self.__dict__, "implementation": implementation})

    def build_plant(self):
        """The plant object the run steps (see :mod:`inverter_plant.implementation`)."""
        config = self.controller
        return self.implementation.build(
            config.plant_model(),
            config.sample_time,
            config.parameters.dc_link_voltage,
            config.computation_delay_samples,
        )


def experiment_names() -> list[str]:
    """Names of the experiments that ship with the package."""
    return sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.yaml"))


def resolve_experiment_path(name_or_path: str | Path) -> Path:
    """A shipped experiment's file by name, or the given path.

    Raises
    ------
    ExperimentError
        When neither exists.
    """
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") and path.is_file():
        return path
    shipped = EXPERIMENTS_DIR / f"{name_or_path}.yaml"
    if shipped.is_file():
        return shipped
    raise ExperimentError(
        f"no experiment {str(name_or_path)!r}: not a YAML file, and not one of "
        f"{', '.join(experiment_names())}"
    )


def load_experiment(name_or_path: str | Path = DEFAULT_EXPERIMENT) -> Experiment:
    """Read and validate an experiment file.

    Parameters
    ----------
    name_or_path : str or Path
        A shipped experiment's name (see :func:`experiment_names`) or a YAML file's path.

    Returns
    -------
    Experiment

    Raises
    ------
    ExperimentError

    Examples
    --------
    >>> e = load_experiment("grid_forming_case_iv")
    >>> e.timeline.end_sample, e.controller.law
    (10000, 'hinf')
    """
    path = resolve_experiment_path(name_or_path)
    try:
        content = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ExperimentError(f"{path}: not valid YAML: {exc}") from exc
    return experiment_from_mapping(content, str(path))


def experiment_from_mapping(content: Any, origin: str = "<mapping>") -> Experiment:
    """Validate an experiment given as a mapping (see :func:`load_experiment`)."""
    if not isinstance(content, dict):
        raise ExperimentError(f"{origin}: an experiment is a mapping of sections")
    unknown = sorted(set(content) - set(SECTIONS))
    if unknown:
        raise ExperimentError(
            f"{origin}: unknown section(s) {', '.join(unknown)}; known: {', '.join(SECTIONS)}"
        )

    def section(name: str) -> dict:
        value = content.get(name) or {}
        if not isinstance(value, dict):
            raise ExperimentError(f"{origin}: section {name!r} must be a mapping")
        return value

    plant = section("plant")
    unknown = sorted(set(plant) - set(PLANT_KEYS))
    if unknown:
        raise ExperimentError(
            f"{origin}: plant: unknown key(s) {', '.join(unknown)}; known: {', '.join(PLANT_KEYS)}"
        )
    try:
        implementation = PlantImplementation.from_mapping(
            {k: plant[k] for k in PlantImplementation.__dataclass_fields__ if k in plant}
        )
    except (TypeError, ValueError) as exc:
        raise ExperimentError(f"{origin}: plant: {exc}") from exc
    try:
        controller = ControllerConfig.from_mapping(
            {
                **section("controller"),
                "plant": plant.get("kind", "grid_forming"),
                "formulation": plant.get("formulation", "physical"),
                "plant_parameters": plant.get("parameters") or {},
            }
        )
    except (ConfigError, TypeError) as exc:
        raise ExperimentError(f"{origin}: controller/plant: {exc}") from exc
    try:
        protection = ProtectionLimits.from_mapping(section("protection"))
    except ValueError as exc:
        raise ExperimentError(f"{origin}: protection: {exc}") from exc
    timeline_section = section("timeline")
    model = controller.plant_model()
    try:
        timeline = Timeline.from_times(
            model.exogenous_inputs,
            controller.sample_time,
            float(timeline_section["end_time"]),
            timeline_section.get("events") or [],
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ExperimentError(f"{origin}: timeline: {exc}") from exc
    metrics = section("metrics")
    reference = metrics.get("reference", model.exogenous_inputs[0])
    output = metrics.get("output", model.output_names[1])
    if reference not in model.exogenous_inputs:
        raise ExperimentError(f"{origin}: metrics: {reference!r} is not an exogenous input")
    if output not in model.output_names:
        raise ExperimentError(f"{origin}: metrics: {output!r} is not an output of the plant")
    frequencies = {s.frequency_hz for s in timeline.steps if s.signal == reference}
    return Experiment(
        name=str(content.get("name", Path(origin).stem)),
        description=str(content.get("description", "")).strip(),
        controller=controller,
        protection=protection,
        implementation=implementation,
        timeline=timeline,
        reference=reference,
        output=output,
        frequency_hz=max(frequencies) if frequencies else 0.0,
        tolerance=float(metrics.get("tolerance", 0.02)),
        source=content,
    )
