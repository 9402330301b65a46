"""The study's figures (PNG, matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from scenario_runner.study.data import _fmt
from scenario_runner.study.verdicts import _number, icov_like, works

if TYPE_CHECKING:
    from scenario_runner.study.run import StudyResult


def _series(records, x="value", y="bandwidth_ratio"):
    xs = np.array([_number(r, x) for r in records])
    ys = np.array([_number(r, y) for r in records])
    return xs, ys


def write_figures(result: StudyResult, directory: Path) -> list[Path]:
    """The study's figures (PNG, matplotlib Agg)."""

    import matplotlib

    from scenario_runner.study.points import PARAMETERS, WeightParameters

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    spec = result.spec
    paths = []

    def save(figure, name):
        figure.tight_layout()
        path = directory / name
        figure.savefig(path, dpi=110)
        plt.close(figure)
        paths.append(path)

    def scatter(axis, records, y, label, color, marker="o"):
        xs, ys = _series(records, y=y)
        ok = np.array([works(r, spec) for r in records], dtype=bool)
        axis.plot(xs, ys, "-", color=color, alpha=0.4, linewidth=1)
        axis.plot(xs[ok], ys[ok], marker, color=color, label=f"{label} (works)", markersize=5)
        axis.plot(
            xs[~ok],
            ys[~ok],
            marker,
            color=color,
            markerfacecolor="none",
            markersize=5,
            label=f"{label} (fails)",
        )

    # 1. ratio vs the Wd pole
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(9, 8), sharex=True)
    entries = (
        ("continuous/physical/wd_pole", "bandwidth_ratio", "physical, K2 reading", "C0", "o"),
        ("continuous/physical/wd_pole", "ratio_k3", "physical, -K3 reading", "C1", "s"),
        ("continuous/paper/wd_pole", "bandwidth_ratio", "paper formulation", "C2", "^"),
        ("discrete/physical/wd_pole", "sampled_bandwidth_ratio", "discrete synthesis", "C3", "D"),
    )
    for line, y, label, color, marker in entries:
        if line in result.lines:
            scatter(top, result.lines[line], y, label, color, marker)
            xs, mm = _series(result.lines[line], y="k2_k3_mismatch_below_omega_i")
            if y != "ratio_k3":
                bottom.plot(xs, mm, marker + "-", color=color, label=label, markersize=4)
    top.axhline(1, color="0.5", linestyle=":")
    top.axhline(10, color="0.5", linestyle="--", linewidth=0.8)
    top.set_xscale("log")
    top.set_yscale("log")
    top.set_ylabel("omega_i / omega_v")
    top.set_title("bandwidth ratio against the pole of Wd (filled: works as sampled)")
    top.legend(fontsize=7, ncol=2)
    bottom.axhline(spec.icov_mismatch, color="0.5", linestyle=":")
    bottom.set_ylabel("|K2+K3| / max(|K2|,|K3|)")
    bottom.set_xlabel("pole of Wd (rad/s)")
    bottom.legend(fontsize=7)
    for axis in (top, bottom):
        axis.grid(True, which="both", alpha=0.3)
    save(figure, "ratio_vs_wd_pole.png")

    # 2. bandwidths against every weight parameter
    names = [n for n in result.lines if n.startswith("continuous/physical/")]
    if names:
        figure, axes = plt.subplots(len(names), 1, figsize=(9, 3.2 * len(names)))
        axes = np.atleast_1d(axes)
        for axis, name in zip(axes, names, strict=True):
            records = result.lines[name]
            for y, style, label in (
                ("omega_i", "o-", "omega_i (K2)"),
                ("omega_i_k3", "s-", "omega_i (-K3)"),
                ("omega_v", "^-", "omega_v"),
            ):
                xs, ys = _series(records, y=y)
                axis.plot(xs, ys, style, markersize=4, label=label)
            bad = [r for r in records if not works(r, spec)]
            if bad:
                xs, _ = _series(bad)
                for x in xs:
                    axis.axvspan(x / 1.15, x * 1.15, color="r", alpha=0.12, linewidth=0)
            twin = axis.twinx()
            xs, gs = _series(records, y="gamma")
            twin.plot(xs, gs, "k:", linewidth=1)
            twin.set_ylabel("gamma (dotted)")
            twin.set_yscale("log")
            parameter = records[0]["parameter"]
            axis.set_xlabel(PARAMETERS[parameter][1])
            axis.set_xscale("log")
            axis.set_yscale("log")
            axis.set_ylabel("rad/s")
            axis.grid(True, which="both", alpha=0.3)
            axis.legend(fontsize=7, loc="best")
            axis.set_title(f"{name}: red bands do not work as sampled", fontsize=9)
        save(figure, "bandwidths_vs_weights.png")

    # 3. gamma vs ratio
    figure, axis = plt.subplots(figsize=(8, 5.5))
    for index, name in enumerate(
        n for n in result.lines if n.startswith(("continuous/physical/", "discrete/physical/"))
    ):
        records = [r for r in result.lines[name] if r.get("status") == "ok"]
        key = "bandwidth_ratio" if name.startswith("continuous") else "sampled_bandwidth_ratio"
        xs, _ = _series(records, y=key)
        gs = np.array([_number(r, "gamma") for r in records])
        ok = np.array([works(r, spec) for r in records], dtype=bool)
        marker = "o" if name.startswith("continuous") else "D"
        color = f"C{index % 10}"
        axis.plot(xs[ok], gs[ok], marker, color=color, label=name, markersize=5)
        axis.plot(xs[~ok], gs[~ok], marker, color=color, markerfacecolor="none", markersize=5)
    axis.set_xscale("log")
    axis.set_yscale("log")
    axis.set_xlabel("omega_i / omega_v")
    axis.set_ylabel("gamma (verified)")
    axis.set_title("gamma against the bandwidth ratio (hollow: fails as sampled)")
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(fontsize=6)
    save(figure, "gamma_vs_ratio.png")

    # 4. stability map
    map_names = [n for n in result.lines if n.startswith("map/")]
    if map_names:
        rows = [result.lines[n] for n in map_names]
        wd = [r["value"] for r in rows[0]]
        wu = [WeightParameters(**row[0]["weights"]).wu_gain for row in rows]
        status = np.zeros((len(rows), len(wd)))
        ratio = np.full((len(rows), len(wd)), np.nan)
        for i, row in enumerate(rows):
            for j, r in enumerate(row):
                if r.get("status") != "ok":
                    status[i, j] = 0
                elif r.get("continuous_stable") is False:
                    status[i, j] = 1
                elif not r.get("discrete_stable"):
                    status[i, j] = 2
                elif not icov_like(r, spec):
                    status[i, j] = 3
                else:
                    status[i, j] = 4
                ratio[i, j] = _number(r, "bandwidth_ratio")
        from matplotlib.colors import ListedColormap

        figure, (left, right) = plt.subplots(1, 2, figsize=(13, 5))
        colours = ListedColormap(["0.2", "tab:purple", "tab:red", "tab:orange", "tab:green"])
        ex = np.log10(wd)
        ey = np.log10(wu)
        left.pcolormesh(ex, ey, status, cmap=colours, vmin=-0.5, vmax=4.5, shading="nearest")
        left.set_title(
            "green: discrete+delay stable, ICOV-like; orange: stable, not ICOV-like;\n"
            "red: discrete+delay unstable; purple: continuous unstable; grey: failed",
            fontsize=8,
        )
        mesh = right.pcolormesh(
            ex, ey, np.log10(np.where(ratio > 0, ratio, np.nan)), shading="nearest", cmap="viridis"
        )
        figure.colorbar(mesh, ax=right, label="log10(omega_i / omega_v)")
        right.set_title("bandwidth ratio (K2 reading)", fontsize=9)
        for axis in (left, right):
            axis.set_xlabel("log10 pole of Wd (rad/s)")
            axis.set_ylabel("log10 gain of Wu")
        save(figure, "stability_map.png")

    # 5. classical ICOV against H-inf
    classical = [n for n in result.lines if n.startswith("classical/")]
    if classical:
        figure, (left, right) = plt.subplots(1, 2, figsize=(13, 5))
        for index, name in enumerate(classical):
            records = result.lines[name]
            xs = np.array([r["value"] for r in records])
            radius = np.array([_number(r, "discrete_spectral_radius") for r in records])
            cycles = np.array([_number(r, "tracking_settling_cycles") for r in records])
            ok = np.array([works(r, spec) for r in records], dtype=bool)
            color = f"C{index}"
            left.plot(xs, radius, "-", color=color, alpha=0.5)
            left.plot(xs[ok], radius[ok], "o", color=color, label=name)
            left.plot(xs[~ok], radius[~ok], "o", color=color, markerfacecolor="none")
            right.plot(xs, cycles, "o-", color=color, label=name)
        left.axhline(1, color="k", linestyle=":")
        left.set_ylabel("discrete spectral radius (delay included)")
        right.axhline(spec.settle_cycles, color="k", linestyle=":")
        right.set_ylabel("tracking settling (grid cycles)")
        for axis in (left, right):
            axis.set_xscale("log")
            axis.set_xlabel("designed omega_i / omega_v")
            axis.grid(True, which="both", alpha=0.3)
            axis.legend(fontsize=7)
        left.set_title("classical ICOV: filled = works as sampled", fontsize=9)
        save(figure, "classical_icov.png")

    # 6. validation runs
    runs = [e for e in result.validation if "_recording" in e]
    if runs:
        figure, axes = plt.subplots(len(runs), 1, figsize=(9, 2.4 * len(runs)), sharex=True)
        axes = np.atleast_1d(axes)
        for axis, entry in zip(axes, runs, strict=True):
            recording = entry["_recording"]
            error = recording.column("v_ref") - recording.column("v")
            axis.plot(recording.time, error, linewidth=0.7)
            axis.set_ylabel("v* - v (V)")
            axis.set_title(
                f"{entry['method']} {entry['role']}: {entry['line']} = {entry['value']:.4g}, "
                f"ratio {_fmt(entry.get('bandwidth_ratio'))}, works {_fmt(entry.get('works'))}",
                fontsize=8,
            )
            axis.grid(True, alpha=0.3)
            limit = max(5.0, float(np.nanmax(np.abs(error[len(error) // 10 :]))) * 1.2)
            axis.set_ylim(-min(limit, 400), min(limit, 400))
        axes[-1].set_xlabel("time (s)")
        save(figure, "validation_runs.png")
    return paths
