"""Command ``robust_analysis [NAME or FILE] --output DIR``: robustness of one design.

Designs the experiment's controller (as ``run_experiment`` does), then analyses the sampled
loop (ZOH plant, discrete controller, computation delay) over the controller's operating set
(:mod:`hinf_controller.operating_set`) with :func:`hinf_controller.robust_stability.
analyze_robustness`, and writes ``robustness.json`` (margin bracket, worst case, disk margins,
Monte Carlo, mu sweep, worst-case performance) and ``robustness.md`` with its figures in
``figures/``. With ``--runs N`` it also runs the experiment N times over the operating set
(:mod:`scenario_runner.monte_carlo`, ``monte_carlo_runs``), ``--ros K`` of them again through
the ROS nodes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI or over ssh

import matplotlib.pyplot as plt  # noqa: E402

from hinf_controller.design import DesignError, design_controller_guarded  # noqa: E402
from hinf_controller.margins import bracket_note, set_verdict  # noqa: E402
from hinf_controller.robust_stability import analyze_robustness  # noqa: E402
from scenario_runner.experiment import DEFAULT_EXPERIMENT, load_experiment  # noqa: E402

__all__ = ["robust_analysis", "write_robustness", "main"]


def robust_analysis(
    name_or_path: str | Path = DEFAULT_EXPERIMENT,
    n_samples: int = 300,
    seed: int = 0,
    mu_grid: int = 40,
    runs: int = 0,
    ros_reruns: int = 0,
    workers: int | None = None,
    scheduler: str | None = None,
) -> dict:
    """Design the experiment's controller and analyse its robustness.

    Parameters
    ----------
    runs : int, default 0
        Monte Carlo runs of the experiment over the operating set
        (:mod:`scenario_runner.monte_carlo`, seeded with `seed`), on the sweep engine
        (`workers`, `scheduler`); none by default.
    ros_reruns : int, default 0
        How many of those runs (the worst first) to repeat through the ROS nodes.

    Returns
    -------
    dict
        :func:`analyze_robustness`'s result with ``experiment``, ``design`` (the design's
        summary) and ``seconds.design`` added; ``monte_carlo_runs`` with `runs`.
    """
    experiment = load_experiment(name_or_path)
    clock = time.perf_counter()
    design = design_controller_guarded(experiment.controller)
    design_seconds = time.perf_counter() - clock
    result = analyze_robustness(
        experiment.controller, design.discrete, n_samples=n_samples, seed=seed, mu_grid=mu_grid
    )
    result["experiment"] = experiment.name
    result["design"] = design.summary()
    result["seconds"]["design"] = design_seconds
    if runs:
        result["monte_carlo_runs"] = _monte_carlo_runs(
            name_or_path, experiment, design, runs, seed, ros_reruns, workers, scheduler
        )
    return result


# --- Monte Carlo runs (scenario_runner.monte_carlo) -----------------------------------------


def _monte_carlo_runs(name_or_path, experiment, design, runs, seed, ros, workers, scheduler):
    from inverter_plant.serialization import json_safe
    from scenario_runner import monte_carlo
    from scenario_runner.experiment import resolve_experiment_path

    clock = time.perf_counter()
    path = resolve_experiment_path(name_or_path).resolve()
    result = monte_carlo.run_monte_carlo(
        path,
        experiment.controller,
        design.discrete,
        runs,
        seed,
        workers=workers,
        scheduler=scheduler,
    )
    result["seconds"] = time.perf_counter() - clock
    if ros:
        clock = time.perf_counter()
        result["ros_reruns"] = monte_carlo.ros_reruns(path, result, design.discrete, ros)
        result["ros_seconds"] = time.perf_counter() - clock
    return json_safe(result)


def _monte_carlo_section(result: dict, folder: Path) -> str:
    from scenario_runner import monte_carlo

    runs = result["monte_carlo_runs"]
    monte_carlo.figure(runs, folder / "figures" / "monte_carlo_runs.png")
    return "\n" + monte_carlo.markdown_section(runs, "monte_carlo_runs.png")


def _figures(result: dict, folder: Path) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    curves = result["curves"]
    names = []
    lower, upper = result["margin_lower"], result["margin_upper"]
    if curves["mu"]:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.loglog(curves["mu_frequency"], curves["mu"], ".-", label="real-mu upper bound (D-G)")
        if curves.get("mu_complex"):
            ax.loglog(
                curves["mu_frequency"],
                curves["mu_complex"],
                ".-",
                alpha=0.5,
                label="complex-mu upper bound (D)",
            )
        ax.axhline(1.0, color="k", lw=0.8, label="1 (the declared set)")
        ax.set_xlabel("frequency (rad/s)")
        ax.set_ylabel("mu upper bound")
        ax.set_title("Structured singular value bound on the unit circle")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(folder / "mu_bound.png", dpi=110)
        plt.close(fig)
        names.append("mu_bound.png")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.hist(curves["monte_carlo_radii"], bins=40)
    ax.axvline(1.0, color="r", lw=1.0, label="stability limit")
    ax.set_xlabel("closed-loop spectral radius")
    ax.set_ylabel("samples")
    mc = result["monte_carlo"]
    ax.set_title(f"Monte Carlo over the declared set (N = {mc['n_samples']}, seed {mc['seed']})")
    ax.legend()
    fig.tight_layout()
    fig.savefig(folder / "monte_carlo.png", dpi=110)
    plt.close(fig)
    names.append("monte_carlo.png")
    if curves["ray_scales"]:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(curves["ray_scales"], curves["ray_spectral_radius"], label="along the worst case")
        ax.axhline(1.0, color="r", lw=1.0)
        if lower is not None and math.isfinite(lower):
            ax.axvline(lower, color="g", ls="--", label=f"margin lower bound {lower:.3g}")
        if upper is not None:
            ax.axvline(upper, color="m", ls="--", label=f"margin upper bound {upper:.3g}")
        ax.axvline(1.0, color="k", lw=0.8, label="declared set")
        ax.set_xlabel("scale of the operating set")
        ax.set_ylabel("spectral radius")
        ax.set_title("Spectral radius on the ray through the worst case found")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(folder / "worst_case_ray.png", dpi=110)
        plt.close(fig)
        names.append("worst_case_ray.png")
    return names


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _markdown(result: dict, figures: list[str]) -> str:
    lower, upper = result["margin_lower"], result["margin_upper"]
    worst = result["worst_case"]
    lines = [f"# Robustness of `{result['experiment']}`", ""]
    decided = set_verdict(lower, upper)
    if decided == "no":
        verdict = (
            f"**Not robustly stable over the declared set**: a destabilizing point lies at "
            f"{_fmt(upper)} of the set."
        )
    elif decided == "yes":
        verdict = f"**Robustly stable over the declared set** (certified to {_fmt(lower)} of it)."
    else:
        verdict = (
            "**Undecided**: no destabilizing point was found inside the set, and the mu bound "
            "does not certify the whole set."
        )
    crossed = bracket_note(lower, upper, result["lft_model"]["max_relative_difference_to_zoh"])
    if crossed:
        verdict += f" Note: {crossed}."
    lines += [
        verdict,
        "",
        "| | value |",
        "|---|---|",
        f"| margin lower bound (1 / real-mu upper bound, D-G scalings) | {_fmt(lower)} |",
        f"| for comparison: 1 / complex-mu upper bound (D-scalings) | "
        f"{_fmt(result.get('margin_lower_complex'))} |",
        f"| margin upper bound (destabilizing point found) | {_fmt(upper)} |",
        f"| worst-case spectral radius (stack's loop) | {_fmt(worst['spectral_radius'], 6)} |",
        f"| frequency of the destabilizing pole | {_fmt(result['worst_frequency'])} rad/s "
        f"({_fmt(result['worst_frequency_hz'])} Hz) |",
        f"| delay | {worst['delay_samples']} samples |",
        "",
        "Worst case found (physical values):",
        "",
        "| parameter | value |",
        "|---|---|",
    ]
    lines += [f"| {name} | {_fmt(value)} |" for name, value in worst["values"].items()]
    lines += [
        "",
        "The operating set (the `delta = -1 .. +1` box):",
        "",
        "| parameter | nominal | at -1 | at +1 |",
        "|---|---|---|---|",
    ]
    for p in result["parameters"]:
        lines.append(
            f"| {p['name']} | {_fmt(p['nominal'])} | {_fmt(p['at_minus_1'])} | "
            f"{_fmt(p['at_plus_1'])} |"
        )
    mc = result["monte_carlo"]
    inside = mc["inside_lower_bound"]
    disk = result["disk_margins"]
    mu = result["mu"]
    lines += [
        "",
        "## Cross-checks",
        "",
        f"- Monte Carlo over the declared set (N = {mc['n_samples']}, seed {mc['seed']}): "
        f"{100 * mc['unstable_fraction']:.1f} % unstable, largest spectral radius "
        f"{_fmt(mc['max_spectral_radius'], 6)}, median {_fmt(mc['median_spectral_radius'], 6)}.",
        f"- Monte Carlo inside the certified box (scale {_fmt(inside['scale'])}, N = "
        f"{inside['n_samples']}): largest spectral radius {_fmt(inside['max_spectral_radius'], 6)}"
        f", {inside['unstable']} unstable points.",
    ]
    if mu is not None:
        lines.append(
            f"- mu: {mu['bound']}; peak {_fmt(mu['peak'])} at {_fmt(mu['peak_frequency'])} rad/s, "
            f"{_fmt(mu['at_infinity'])} at z = infinity (well-posedness), {mu['frequency_points']} "
            f"unit-circle points, Delta of size {mu['lft_size']}. Certified at those points only."
        )
    model = result["lft_model"]
    lines += [
        f"- The LFT represents the {model['model']}; its largest relative difference to the "
        f"stack's ZOH plant over {model['points_compared']} points of the set is "
        f"{_fmt(model['max_relative_difference_to_zoh'], 3)} (the lower bound is the margin of "
        "that model; the upper bound and the Monte Carlo use the ZOH plant).",
        "",
        "## Disk margins at the modulator input (at delta = 0)",
        "",
    ]
    if "error" in disk:
        lines.append(f"Not computed: {disk['error']}")
    else:
        lines += [
            "| disk margin | gain margin | phase margin | at |",
            "|---|---|---|---|",
            f"| {_fmt(disk['disk_margin'])} | {_fmt(disk['gain_margin'])} "
            f"({_fmt(disk['gain_margin_db'])} dB) | {_fmt(disk['phase_margin_deg'])} deg | "
            f"{_fmt(disk['frequency'])} rad/s |",
        ]
    perf = result["performance"]
    lines += [
        "",
        "## Worst-case performance (weighted channels of the discrete loop)",
        "",
        f"{perf['points']} points of the set evaluated (centre, vertices, Monte Carlo), "
        f"{perf['unstable_points']} of them unstable (infinite norm).",
        "",
        "| channel | nominal | worst over the stable points | at | frequency |",
        "|---|---|---|---|---|",
    ]
    for channel, label in (("tracking", "Ws S (reference to Ws e)"), ("disturbance", "Ws T_ed Wd")):
        entry = perf[channel]
        where = ", ".join(f"{k} {_fmt(v, 3)}" for k, v in entry.get("worst_values", {}).items())
        lines.append(
            f"| {label} | {_fmt(entry['nominal'])} | {_fmt(entry.get('worst'))} | {where} | "
            f"{_fmt(entry.get('worst_frequency'))} rad/s |"
        )
    seconds = result["seconds"]
    lines += [
        "",
        f"Time: design {_fmt(seconds.get('design'), 3)} s, analysis {_fmt(seconds['total'], 3)} s.",
        "",
    ]
    lines += [f"![{name}](figures/{name})" for name in figures]
    return "\n".join(lines) + "\n"


def write_robustness(result: dict, output: str | Path) -> Path:
    """Write ``robustness.json``, ``robustness.md`` and ``figures/`` into `output`."""
    folder = Path(output)
    folder.mkdir(parents=True, exist_ok=True)
    figures = _figures(result, folder / "figures")
    (folder / "robustness.json").write_text(json.dumps(result, indent=2, allow_nan=False))
    markdown = _markdown(result, figures)
    if "monte_carlo_runs" in result:
        markdown += _monte_carlo_section(result, folder)
    (folder / "robustness.md").write_text(markdown)
    return folder


def main(argv: list[str] | None = None) -> int:
    """Command line: ``robust_analysis [NAME or FILE] --output DIR``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiment", nargs="?", default=DEFAULT_EXPERIMENT)
    parser.add_argument("--output", type=Path, required=True)
    parser.add_argument("--samples", type=int, default=300, help="Monte Carlo points")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mu-grid", type=int, default=40, help="unit-circle points of mu")
    parser.add_argument("--runs", type=int, default=0, help="Monte Carlo runs of the experiment")
    parser.add_argument("--ros", type=int, default=0, help="of them, re-run through ROS nodes")
    parser.add_argument("--workers", type=int, default=None, help="local dask workers (0: here)")
    parser.add_argument("--scheduler", default=None, help="a running dask scheduler's address")
    args = parser.parse_args(argv)
    try:
        result = robust_analysis(
            args.experiment,
            args.samples,
            args.seed,
            args.mu_grid,
            runs=args.runs,
            ros_reruns=args.ros,
            workers=args.workers,
            scheduler=args.scheduler,
        )
    except (DesignError, ValueError) as exc:
        print(f"robust_analysis: {exc}", file=sys.stderr)
        return 1
    folder = write_robustness(result, args.output)
    print(
        f"margin [{_fmt(result['margin_lower'])}, {_fmt(result['margin_upper'])}] "
        f"worst spectral radius {_fmt(result['worst_case']['spectral_radius'], 6)}; "
        f"written to {folder}"
    )
    if "monte_carlo_runs" in result:
        summary = result["monte_carlo_runs"]["summary"]
        print(f"Monte Carlo runs: {summary['trips']} of {summary['n_runs']} tripped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
