"""The study's output layer on a small hand-made result: data files, figures, study.md, and the
rules that choose each qualitative statement (the numbers change, the sentence changes).

Nothing here synthesizes a controller: the records are written by hand, with the fields the
study's evaluation would record.
"""

import copy
import csv
import functools
import json
import math

import numpy as np
import pytest

from hinf_controller.config import ControllerConfig
from scenario_runner import study
from scenario_runner.closed_loop import Recording
from scenario_runner.study import rules as rules
from scenario_runner.study.data import read_result
from scenario_runner.study.markdown import study_markdown
from scenario_runner.study.text import _ws_crossover

PARAMETERS = ControllerConfig().parameters
OMEGA_LC = PARAMETERS.omega_lc
OMEGA_R = PARAMETERS.omega_r


def record(point, **fields):
    """A record as the study's evaluation writes it, for a point, with chosen fields."""
    omega_i = fields.pop("omega_i", 2000.0)
    omega_v = fields.pop("omega_v", 1.2 * OMEGA_LC)
    ratio = omega_i / omega_v if omega_i is not None else None
    out = {
        **point,
        "status": "ok",
        "gamma": 2.0,
        "gamma_sb10ad": 2.0,
        "true_norm": 2.0,
        "controller_order": 10,
        "omega_i": omega_i,
        "omega_v": omega_v,
        "bandwidth_ratio": ratio,
        "omega_i_k3": 2 * omega_i if omega_i is not None else None,
        "ratio_k3": 2 * ratio if ratio is not None else None,
        "norm_peak_frequency": 0.8 * omega_v,
        "k2_k3_mismatch_below_omega_i": 0.3,
        "k3_over_k2_max": 1.2,
        "sampled_omega_i": omega_i,
        "sampled_omega_v": omega_v,
        "sampled_bandwidth_ratio": ratio,
        "continuous_stable": True,
        "discrete_stable": True,
        "discrete_spectral_radius": 0.98,
        "simulated": point["simulate"],
        "trip_reason": None,
        "tracking_settling_cycles": 1.2,
        "disturbance_settling_cycles": 1.0,
        "disturbance_peak_relative": 0.02,
        "elapsed_s": 0.5,
        "cached": False,
        "key": f"{point['line']}:{point['value']:.6g}",
    }
    if point["method"] == "classical":
        out["icov_omega_i_target"] = point["config"]["icov_omega_i"]
        out["icov_omega_v_target"] = point["config"]["icov_omega_v"]
        out["resonant_bandwidth"] = 10.0
    out.update(fields)
    return out


def unstable(**fields):
    return {"discrete_stable": False, "discrete_spectral_radius": 1.2, **fields}


WD_VALUES = (1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0, 1e3, 1e4)


def wd_fields(value):
    """The Wd-pole line's shape: no ICOV reading below 0.01 rad/s, ICOV-like up to 100."""
    if value < 0.01:
        return {
            "omega_i": OMEGA_R,
            "omega_i_k3": 10.0,
            "omega_v": 1e8,
            "k2_k3_mismatch_below_omega_i": 1.9,
            "gamma": 1.6,
            "norm_peak_frequency": OMEGA_R,
        }
    if value <= 100:
        k3 = 400.0 * (1 + math.log10(value / 0.01))
        return {
            "omega_i": 0.5 * k3,
            "omega_i_k3": k3,
            "omega_v": 7000.0 - 100 * math.log10(value),
            "k2_k3_mismatch_below_omega_i": 0.3,
            "gamma": 1.6,
            "norm_peak_frequency": OMEGA_R,
        }
    return {
        "omega_i": 1500.0,
        "omega_i_k3": 4800.0,
        "omega_v": 9000.0 + value,
        "k2_k3_mismatch_below_omega_i": 0.8,
        "gamma": 3.0 + math.log10(value),
    }


def weight_line(method, parameter, values, fields, formulation="physical", simulate=True):
    name = f"{method}/{formulation}/{parameter}"
    points = [
        study.make_point(
            parameter, v, method, line=name, formulation=formulation, simulate_run=simulate
        )
        for v in values
    ]
    return name, [record(p, **fields(p["value"])) for p in points]


def other_fields(parameter):
    """Wu/Ws lines: omega_v near the LC resonance, omega_i (-K3) rising with the value, the
    top value unstable as sampled."""
    values = {"wu_gain": (1e-3, 1e-2, 0.1, 1.0), "wu_corner": (10.0, 100.0, 1e3, 1e4)}
    values["ws_gain"] = (1.0, 10.0, 100.0, 1e3)

    def fields(value):
        index = values[parameter].index(value)
        out = {
            "omega_i": 1000.0 + 300 * index,
            "omega_i_k3": 2000.0 + 800 * index,
            "omega_v": (1.2 + 0.2 * index) * OMEGA_LC,
            "gamma": 1.0 + index,
            "k2_k3_mismatch_below_omega_i": 0.3 if index == 1 else 0.6,
        }
        if index == 3:
            out.update(unstable())
        return out

    return values[parameter], fields


def classical_line():
    name = "classical/omega_v=500Hz"
    omega_v = 2 * math.pi * 500
    out = []
    for ratio, fields in (
        (1.0, {"tracking_settling_cycles": 6.0, "icov_omega_v_target": 1000.0}),
        (2.0, {}),
        (5.0, {}),
        (10.0, unstable(tracking_settling_cycles=None, simulated=False)),
    ):
        point = study.make_point(
            "icov_ratio_at_omega_v",
            ratio,
            "classical",
            line=name,
            config_changes={"icov_omega_v": omega_v, "icov_omega_i": ratio * omega_v},
        )
        out.append(
            record(
                point,
                omega_i=0.6 * ratio * omega_v,
                omega_v=omega_v,
                gamma=None,
                **fields,
            )
        )
    return name, out


def small_result():
    """A fresh copy of the hand-made result (built once: making points parses weights)."""
    return copy.deepcopy(_small_result())


@functools.cache
def _small_result():
    """A hand-made StudyResult with every section of the study (a few points per line)."""
    lines = dict([weight_line("continuous", "wd_pole", WD_VALUES, wd_fields)])
    for parameter in ("wu_gain", "wu_corner", "ws_gain"):
        values, fields = other_fields(parameter)
        name, records = weight_line("continuous", parameter, values, fields)
        lines[name] = records
    name, records = weight_line(
        "continuous",
        "wd_pole",
        WD_VALUES,
        lambda v: {
            **wd_fields(v),
            "omega_i": None,
            "bandwidth_ratio": None,
            "k3_over_k2_max": 0.0,
            "k2_k3_mismatch_below_omega_i": 1.0,
        },
        formulation="paper",
        simulate=False,
    )
    lines[name] = records
    for parameter in ("wd_pole", "wu_gain", "wu_corner", "ws_gain"):
        source = lines[f"continuous/physical/{parameter}"]
        name = f"discrete/physical/{parameter}"
        lines[name] = [
            {
                **copy.deepcopy(r),
                "line": name,
                "method": "discrete",
                "gamma": 1.2 * r["gamma"],
                "discrete_stable": True,
                "discrete_spectral_radius": 0.97,
            }
            for r in source
        ]
    for wu_gain in (1e-3, 1e-2):
        name = f"map/wu_gain={wu_gain:.3g}"
        weights = study.WeightParameters(wu_gain=wu_gain)
        lines[name] = [
            record(
                study.make_point("wd_pole", v, line=name, weights=weights, simulate_run=False),
                **wd_fields(v),
            )
            for v in WD_VALUES
        ]
    name, records = classical_line()
    lines[name] = records

    structure = []
    for point in study.structure_points():
        fields = {"k3_over_k2_max": 1.36, "k2_k3_mismatch_below_omega_i": 0.45}
        if point["config"]["formulation"] == "paper":
            fields = {"k3_over_k2_max": 0.0, "k2_k3_mismatch_below_omega_i": 1.0, "omega_i": None}
            fields["bandwidth_ratio"] = None
        elif "LC factor" in point["label"]:
            fields["k2_k3_mismatch_below_omega_i"] = 0.4
        elif point["label"].startswith("Wd = 1"):
            fields = {"k3_over_k2_max": 8.0, "k2_k3_mismatch_below_omega_i": 1.1}
        entry = record(point, **fields)
        entry["label"] = point["label"]
        structure.append(entry)

    wd = lines["continuous/physical/wd_pole"]
    chosen_point = study.point_like(wd[2], 0.012, line="continuous/physical/wd_pole (bisection)")
    chosen = record(chosen_point, omega_i=30.0, omega_v=1.4e5)
    beyond = study.point_like(wd[2], 0.011, line="continuous/physical/wd_pole (bisection)")
    beyond = record(beyond, **{**wd_fields(1e-3), "k2_k3_mismatch_below_omega_i": 1.2})
    wu = lines["continuous/physical/wu_gain"]
    good_wu = record(study.point_like(wu[2], 0.3, line=wu[2]["line"] + " (bisection)"))
    bad_wu = record(study.point_like(wu[2], 0.4, line=wu[2]["line"] + " (bisection)"), **unstable())
    ws = lines["continuous/physical/ws_gain"]
    good_ws = record(study.point_like(ws[2], 300.0, line=ws[2]["line"] + " (bisection)"))
    bad_ws = record(study.point_like(ws[2], 400.0, line=ws[2]["line"] + " (bisection)"))
    bad_ws.update(unstable())

    def boundary(predicate, good, bad):
        return {
            "line": good["line"].replace(" (bisection)", ""),
            "parameter": good["parameter"],
            "method": good["method"],
            "predicate": predicate,
            "good": good,
            "bad": bad,
            "evaluations": [good, bad],
            "rounds": 1,
        }

    boundaries = [
        boundary("acceptable", chosen, beyond),
        boundary("works", good_wu, bad_wu),
        boundary("works", good_ws, bad_ws),
    ]
    discrete_best = lines["discrete/physical/wd_pole"][3]
    time = np.linspace(0, 0.3, 61)
    recording = Recording(
        ("time", "v_ref", "v"), np.column_stack([time, 150 + 0 * time, 149 + 0 * time])
    )
    validation = [
        {
            "method": "continuous",
            "role": "chosen",
            "line": chosen["line"],
            "value": chosen["value"],
            "bandwidth_ratio": chosen["bandwidth_ratio"],
            "runner": "in process (simulate)",
            "tracking_settling_cycles": 1.0,
            "disturbance_settling_cycles": 1.0,
            "disturbance_peak_relative": 0.02,
            "works": True,
            "_recording": recording,
        }
    ]
    chosen_map = {
        "continuous/bandwidth_ratio": chosen,
        "continuous/sampled_bandwidth_ratio": chosen,
        "discrete/bandwidth_ratio": discrete_best,
        "discrete/sampled_bandwidth_ratio": discrete_best,
        "continuous/boundaries": [],
        "discrete/boundaries": [],
    }
    timings = {"continuous_sweeps_s": 1.0, "total_s": 2.0, "points_computed": 3, "cache_hits": 4}
    return study.StudyResult(
        lines,
        boundaries,
        structure,
        chosen_map,
        validation,
        study.Spec(),
        study.StudyPlan(per_decade=1),
        timings,
    )


@pytest.fixture(scope="module")
def baseline():
    result = small_result()
    return result, study_markdown(result)


def test_write_data_figures_and_markdown_produce_their_files(tmp_path, baseline):
    result, _ = baseline
    paths = study.write_data(result, tmp_path)
    assert sorted(p.name for p in paths) == [
        "boundaries.json",
        "points.csv",
        "points.json",
        "summary.json",
    ]
    rows = list(csv.DictReader(open(tmp_path / "points.csv")))
    expected = sum(len(rs) for rs in result.lines.values()) + len(result.structure)
    expected += sum(len(b["evaluations"]) for b in result.boundaries)
    assert len(rows) == expected
    assert rows[0]["works"] == "True" and rows[0]["icov_like"] == "False"  # Wd 1e-4: no reading
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "_recording" not in summary["validation"][0]
    assert summary["chosen"]["continuous/bandwidth_ratio"]["value"] == 0.012
    figures = study.write_figures(result, tmp_path / "figures")
    assert sorted(p.name for p in figures) == [
        "bandwidths_vs_weights.png",
        "classical_icov.png",
        "gamma_vs_ratio.png",
        "ratio_vs_wd_pole.png",
        "stability_map.png",
        "validation_runs.png",
    ]
    assert all(p.stat().st_size > 10_000 for p in figures)


def test_markdown_has_every_section_and_the_tables(baseline):
    _, text = baseline
    for heading in (
        "## Setup",
        "## Case IV as synthesized here",
        "## Question 1",
        "## Question 2",
        "## Question 3",
        "## The smallest working ratio",
        "## The classical ICOV loop designed at a given ratio",
        "## Past the paper",
        "## Differences from the paper",
    ):
        assert heading in text
    assert "| physical | 2 | 2e+03 | 6.93e+03 | 0.289 |" in text  # case IV row
    assert "| classical/omega_v=500Hz | 10 |" in text
    assert "resonant gain 100 times Kp, width 10 rad/s" in text
    assert "Run: 3 points computed, 4 from the cache, 2 s in total" in text


def flip(mutate):
    result = small_result()
    mutate(result)
    return study_markdown(result)


def set_fields(records, **fields):
    for r in records:
        r.update(fields)


def line(result, name):
    return result.lines[name]


def others(result):
    return [
        r
        for p in ("wu_gain", "wu_corner", "ws_gain")
        for r in result.lines[f"continuous/physical/{p}"]
    ]


def structure(result, formulation, label):
    return next(
        r
        for r in result.structure
        if r["config"]["formulation"] == formulation and r["label"] == label
    )


def spread_omega_v(result):
    for name in ("wu_gain", "wu_corner", "ws_gain"):
        for index, r in enumerate(line(result, f"continuous/physical/{name}")):
            r["omega_v"] *= 1 + 3 * index


def shuffle_k3(result):
    records = line(result, "continuous/physical/wu_gain")
    for r, k3 in zip(records, (5000.0, 2000.0, 4000.0, 3000.0), strict=True):
        r["omega_i_k3"] = k3


def follow_crossover(result):
    for r in line(result, "continuous/physical/ws_gain"):
        r["omega_v"] = 2 * _ws_crossover(r["value"])


def keep_low_channel(result):
    for r in line(result, "continuous/physical/wd_pole")[:2]:
        r["omega_i_k3"] = 3000.0


def calm_wd_omega_v(result):
    for r in line(result, "continuous/physical/wd_pole"):
        r["omega_v"] = min(r["omega_v"], 9000.0)


def gamma_follows_omega_i_at_grid(result):
    for r in line(result, "continuous/physical/wd_pole"):
        if r["norm_peak_frequency"] == OMEGA_R:
            r["gamma"] = r["omega_i"] / 100


def peaks_far_above(result):
    for name in ("wd_pole", "wu_gain", "wu_corner", "ws_gain"):
        for r in line(result, f"continuous/physical/{name}"):
            r["norm_peak_frequency"] = 10 * r["omega_v"]


def vary_wd_gamma(result):
    for index, r in enumerate(line(result, "continuous/physical/wd_pole")):
        r["gamma"] = 1.6 * 2**index


def paper_uses_k3(result):
    for r in line(result, "continuous/paper/wd_pole"):
        r["k3_over_k2_max"] = 0.05


def lc_factor(result, mismatch):
    structure(result, "physical", "case IV, Ws without the LC factor")[
        "k2_k3_mismatch_below_omega_i"
    ] = mismatch


def flat_wd_k3(result, value):
    label = "Wd = 1 over the band (pole at 1e9 rad/s, like case II)"
    structure(result, "physical", label)["k3_over_k2_max"] = value


def bound_ratio(result):
    for records in (*result.lines.values(), *(b["evaluations"] for b in result.boundaries)):
        for r in records:
            if r["method"] == "continuous" and r["bandwidth_ratio"] is not None:
                r["bandwidth_ratio"] = max(r["bandwidth_ratio"], 1e-4)


def stable_beyond(result):
    for b in result.boundaries:
        if b["predicate"] == "works":
            b["bad"].update(discrete_stable=True, tracking_settling_cycles=3.0)


def different_boundaries(result):
    result.boundaries[1]["good"]["omega_v"] = 2e4


def classical_overlap(result):
    line(result, "classical/omega_v=500Hz")[0]["icov_omega_v_target"] = 4000.0


def classical_measured_above(result):
    for r in line(result, "classical/omega_v=500Hz"):
        r["bandwidth_ratio"] = 2 * r["value"]


def chosen_ratio(result, ratio):
    result.chosen["continuous/bandwidth_ratio"]["bandwidth_ratio"] = ratio


def cheaper_discrete(result):
    line(result, "discrete/physical/wu_gain")[0]["gamma"] = 0.1


def continuous_too_slow(result, lines):
    """The top design of some Wu/Ws lines stable once discretized, but too slow."""
    for name in lines:
        line(result, f"continuous/physical/{name}")[3].update(
            discrete_stable=True, tracking_settling_cycles=3.0
        )


def discrete_fails_too(result):
    for name in ("wu_gain", "wu_corner", "ws_gain"):
        line(result, f"discrete/physical/{name}")[3].update(discrete_stable=False)


def case_iv_ratio(result, ratio):
    base = structure(result, "physical", "case IV")
    base["bandwidth_ratio"] = ratio


def low_wd_fail(result):
    for r in line(result, "continuous/physical/wd_pole")[:2]:
        r["tracking_settling_cycles"] = 5.0


def low_wd_icov(result):
    for r in line(result, "continuous/physical/wd_pole")[:2]:
        r["k2_k3_mismatch_below_omega_i"] = 0.2


def wd_rises(result):
    for r in line(result, "continuous/physical/wd_pole"):
        r["omega_v"] = 1000.0 * (1 + math.log10(r["value"] / 1e-5))


#: (rule, mutation, a phrase of the baseline text, the phrase that replaces it)
def continuous_over_set(result, radius):
    """Every continuous record checked over the set, at this largest spectral radius; the
    smallest ratio over the set chosen as the study does."""
    from scenario_runner.study.boundaries import smallest_ratio
    from scenario_runner.study.verdicts import acceptable_over_set

    pool = [r for n, rs in result.lines.items() if n.startswith("continuous/") for r in rs]
    set_fields(pool, set_max_spectral_radius=radius, set_unstable_points=0, set_points=73)
    physical = [r for r in pool if r["line"].startswith("continuous/physical/")]
    result.chosen["continuous/bandwidth_ratio/over_set"] = smallest_ratio(
        physical, result.spec, "bandwidth_ratio", acceptable_over_set
    )


FLIPS = [
    (
        "pinning",
        spread_omega_v,
        "sits just above the filter resonance",
        "so these weights do move the outer bandwidth",
    ),
    (
        "monotonic",
        shuffle_k3,
        "changes monotonically with each of them",
        "changes monotonically with some of them only",
    ),
    (
        "omega_v reach",
        calm_wd_omega_v,
        "Only the Wd pole moves omega_v far, at its low end",
        "and the split of the controller into K2 and K3.\n",
    ),
    (
        "crossover",
        follow_crossover,
        "so omega_v does not follow the crossover of Ws",
        "so omega_v does follow the crossover of Ws, as the paper suggests",
    ),
    (
        "channels fade",
        keep_low_channel,
        "the current channel fades",
        "the current channel stays; only the balance of K2 and K3 is lost",
    ),
    (
        "trend",
        wd_rises,
        "omega_v (6.8e+03 - 1e+08 rad/s) does not follow it monotonically",
        "omega_v (2e+03 - 1e+04 rad/s) rises with it",
    ),
    (
        "gamma explains",
        gamma_follows_omega_i_at_grid,
        "so gamma there says nothing about either loop",
        "yet gamma there still follows a bandwidth",
    ),
    (
        "peak place",
        peaks_far_above,
        "prices the loop around the outer bandwidth",
        "prices the loop above the outer bandwidth",
    ),
    (
        "gamma floor",
        vary_wd_gamma,
        "have gamma within 10 % of its floor",
        "gamma does not predict omega_i/omega_v.",
    ),
    ("k3 use", paper_uses_k3, "does not use i_inv at all", "uses i_inv only weakly"),
    (
        "lc factor",
        lambda r: lc_factor(r, 0.7),
        "The LC factor of Ws is not what forces it",
        "The LC factor of Ws keeps case IV inside the limit",
    ),
    (
        "k3 dominates",
        lambda r: flat_wd_k3(r, 0.5),
        "K3 dominates K2 (see the Wd = 1 row)",
        "K3 does not dominate K2",
    ),
    (
        "lower bound",
        bound_ratio,
        "the ratio can be pushed toward 0",
        "no working design has a ratio 10 times smaller",
    ),
    (
        "failure kinds",
        stable_beyond,
        "is unstable as sampled: the bandwidths become",
        "is still stable as sampled and misses the 2-cycle settling",
    ),
    (
        "same controller",
        different_boundaries,
        "end at the same controller",
        "end at different controllers",
    ),
    (
        "classical separation",
        classical_overlap,
        "(omega_v alone separates them)",
        "(the settling depends on both bandwidths)",
    ),
    (
        "classical measured",
        classical_measured_above,
        "are below the designed ones (the PR term",
        "are not below the designed ones",
    ),
    (
        "below one",
        lambda r: chosen_ratio(r, 0.5),
        "work at measured ratios far below 1",
        "work at measured ratios below 1",
    ),
    (
        "discrete cost",
        cheaper_discrete,
        "it is the sampled-data cost including the delay",
        "not always, so it is not simply the sampled-data cost",
    ),
    (
        "rescued",
        lambda r: continuous_too_slow(r, ("wu_gain", "wu_corner", "ws_gain")),
        "unaware of the delay, becomes unstable once discretized",
        "still stable once discretized, misses the spec",
    ),
    (
        "rescued",
        lambda r: continuous_too_slow(r, ("wu_gain",)),
        "unaware of the delay, becomes unstable once discretized",
        "the others too slow",
    ),
    (
        "rescued",
        discrete_fails_too,
        "unaware of the delay, becomes unstable once discretized",
        "at no grid point does only the direct design work",
    ),
    (
        "paper order",
        lambda r: case_iv_ratio(r, 500.0),
        "does not match either",
        "the order of magnitude of the ratio does match",
    ),
    (
        "low Wd run",
        low_wd_fail,
        "and they work: 2 of 2 pass the run",
        "and they fail, as in the paper: 0 of 2 pass the run",
    ),
    ("low Wd reading", low_wd_icov, "with no ICOV reading (mismatch", "all ICOV-like (mismatch"),
    (
        "over the set, some work",
        lambda r: continuous_over_set(r, 0.99),
        "- continuous: 0 of the",
        "- continuous: the smallest ICOV-like ratio that works over the whole set is 0.0278",
    ),
    (
        "over the set, none works",
        lambda r: continuous_over_set(r, 1.01),
        "- continuous: 0 of the",
        "- continuous: none of the",
    ),
]


@pytest.mark.parametrize(("rule", "mutate", "before", "after"), FLIPS, ids=[f[0] for f in FLIPS])
def test_each_statement_follows_its_numbers(baseline, rule, mutate, before, after):
    _, text = baseline
    changed = flip(mutate)
    assert before in text and after not in text
    assert after in changed and before not in changed


def test_the_baseline_text_is_the_one_the_rules_choose(baseline):
    _, text = baseline
    for phrase in (
        "sits just above the filter resonance",
        "changes monotonically with each of them",
        "Only the Wd pole moves omega_v far, at its low end",
        "so omega_v does not follow the crossover of Ws",
        "the current channel fades",
        "prices the loop around the outer bandwidth",
        "have gamma within 10 % of its floor",
        "does not use i_inv at all",
        "The LC factor of Ws is not what forces it",
        "K3 dominates K2 (see the Wd = 1 row)",
        "the ratio can be pushed toward 0",
        "is unstable as sampled: the bandwidths become too high for 20 kHz",
        "end at the same controller",
        "(omega_v alone separates them)",
        "it is the sampled-data cost including the delay",
        "unaware of the delay, becomes unstable once discretized",
        "does not match either",
        "and they work: 2 of 2 pass the run",
        "with no ICOV reading (mismatch",
    ):
        assert phrase in text, phrase


# The rules alone, each both ways ---------------------------------------------------------


def test_the_answer_over_the_set_both_ways():
    assert rules.over_set_answer(0, 0, 0, math.nan) == "no working design"
    assert rules.over_set_answer(5, 4, 1, 0.3) == "unchecked"  # one record predates the check
    assert rules.over_set_answer(5, 5, 0, math.nan) == "none"
    assert rules.over_set_answer(5, 5, 1, 0.3) == "smallest"
    assert rules.over_set_answer(5, 5, 1, math.nan) == "no ICOV reading"


def test_points_csv_keeps_the_set_check(tmp_path, baseline):
    result = small_result()
    continuous_over_set(result, 0.99)
    study.write_data(result, tmp_path)
    rows = list(csv.DictReader(open(tmp_path / "points.csv")))
    checked = [r for r in rows if r["line"].startswith("continuous/") and r["line"] in result.lines]
    assert checked and {r["set_max_spectral_radius"] for r in checked} == {"0.99"}


def test_rules_choose_by_their_thresholds():
    t = rules.STRONG_CORRELATION
    assert rules.correlation_trend(t) == "rises" and rules.correlation_trend(t - 0.01) == "none"
    assert (
        rules.correlation_trend(-t) == "falls" and rules.correlation_trend(math.nan) == "unranked"
    )
    assert rules.correlation_signs([0.9, -0.8]) == "mixed"
    assert rules.correlation_signs([0.9, 0.8, -0.1]) == "one sign"
    assert rules.correlation_signs([0.1]) == "none"
    assert rules.outer_bandwidth_pinning([1.2, 2.5]) == "at resonance"
    assert rules.outer_bandwidth_pinning([0.5, 1.0]) == "pinned"
    assert rules.outer_bandwidth_pinning([1.0, 1.0 * rules.PINNED_SPREAD * 1.01]) == "moves"
    assert rules.monotonic_lines([0.9, -0.95]) == "all"
    assert rules.monotonic_lines([0.9, 0.2]) == "some"
    assert rules.monotonic_lines([0.1]) == "none"
    assert rules.omega_v_reach(100.0, 2.0) == "only wd"
    assert rules.omega_v_reach(100.0, 20.0) == "several"
    assert rules.omega_v_reach(2.0, 2.0) == "none"
    assert rules.where_extreme(0.1, [1.0, 10.0]) == "below"
    assert rules.where_extreme(100.0, [1.0, 10.0]) == "above"
    assert rules.where_extreme(5.0, [1.0, 10.0]) == "inside"
    assert rules.where_extreme(5.0, []) == "no range"
    assert rules.crossover_following([1.0, 2.9]) == "follows"
    assert rules.crossover_following([1.0, 3.1]) == "does not follow"
    assert rules.channels_fade([10.0], [400.0, 900.0]) == "fade"
    assert rules.channels_fade([500.0], [400.0, 900.0]) == "kept"
    assert rules.channels_fade([], [400.0]) == "unknown"
    assert rules.gamma_explains(0.2, -0.3) == "neither"
    assert rules.gamma_explains(0.2, -0.8) == "some"
    assert rules.peak_place(0.8) == "around"
    assert rules.peak_place(0.2) == "below" and rules.peak_place(4.0) == "above"
    assert rules.gamma_predicts_ratio(0.75) == "predicts"
    assert rules.gamma_predicts_ratio(-0.3) == "does not"
    assert rules.ratio_at_gamma_floor([1.0, 1.05, 3.0], [1e-4, 1.0, 5.0])[:2] == ("moves", 2)
    assert rules.ratio_at_gamma_floor([1.0, 1.05, 3.0], [0.5, 1.0, 5.0])[:2] == ("fixed", 2)
    assert rules.k3_use(0.0) == "unused" and rules.k3_use(0.5) == "used"
    assert rules.k3_use(0.01) == "weak" and rules.k3_use(math.nan) == "unknown"
    assert rules.k3_dominates(1.5) and not rules.k3_dominates(0.9)
    assert rules.i_inv_reachability(1e-11, 1.0) == "structural"
    assert rules.i_inv_reachability(0.5, 1.0) == "not structural"
    assert rules.lc_factor_role(0.45, 0.4, 0.5) == "not needed"
    assert rules.lc_factor_role(0.45, 0.6, 0.5) == "needed"
    assert rules.lc_factor_role(0.6, 0.45, 0.5) == "hinders"
    assert rules.lc_factor_role(0.6, 0.7, 0.5) == "neither"
    assert rules.ratio_lower_bound(1e-3, 1e-5) == "unbounded"
    assert rules.ratio_lower_bound(1e-3, 5e-4) == "bounded"
    assert rules.failure_kinds(2, 0) == "unstable" and rules.failure_kinds(0, 2) == "slow"
    assert rules.failure_kinds(1, 1) == "both" and rules.failure_kinds(0, 0) == "none"
    assert rules.same_controller([1.0e4, 1.02e4])
    assert not rules.same_controller([1.0e4, 1.2e4]) and not rules.same_controller([1.0e4])
    assert rules.omega_v_separates([100.0, 200.0], [300.0]) == "separates"
    assert rules.omega_v_separates([100.0, 400.0], [300.0]) == "overlaps"
    assert rules.share(3, 3) == "all" and rules.share(1, 3) == "some"
    assert rules.share(0, 3) == "none" and rules.share(0, 0) == "none"
    assert rules.below_one(0.05) == "far below" and rules.below_one(0.5) == "below"
    assert rules.below_one(2.0) == "not below" and rules.below_one(math.nan) == "not below"
    assert rules.matches_paper_order(500.0) == "matches"
    assert rules.matches_paper_order(0.27) == "differs"


def test_a_result_read_back_from_its_data_files_renders_the_same_study_md(tmp_path):
    plan = study.StudyPlan(
        per_decade=1,
        parameters=("wd_pole",),
        discrete=False,
        paper_formulation=False,
        stability_map=False,
        classical=False,
    )
    lines = {
        name: [record(p, **wd_fields(p["value"])) for p in points]
        for name, points in study.weight_lines(plan, "continuous").items()
    }
    structure = []
    for point in study.structure_points():
        entry = record(point, k3_over_k2_max=1.3, k2_k3_mismatch_below_omega_i=0.45)
        entry["label"] = point["label"]
        structure.append(entry)
    records = lines["continuous/physical/wd_pole"]
    chosen = {"continuous/bandwidth_ratio": records[5], "continuous/sampled_bandwidth_ratio": None}
    timings = {"total_s": 1.0, "points_computed": 0, "cache_hits": 18}
    result = study.StudyResult(lines, [], structure, chosen, [], study.Spec(), plan, timings)
    study.write_data(result, tmp_path)
    again = read_result(tmp_path)
    assert again.plan == plan and again.spec == result.spec
    assert study_markdown(again) == study_markdown(result)
    (tmp_path / "points.csv").write_text(
        (tmp_path / "points.csv").read_text().replace("continuous/physical/wd_pole,", "x,", 1)
    )
    with pytest.raises(ValueError, match="does not hold the plan's points"):
        read_result(tmp_path)
