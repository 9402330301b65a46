"""The search for the paper's plant (``paper_plant``): the residual, the search code on a
planted optimum, and the command's output on a tiny grid (all in this process)."""

import json
import math

import numpy as np
import pytest

from scenario_runner import paper_plant
from scenario_runner.paper_plant import (
    PAPER_GAMMAS,
    SPACE,
    SearchPlan,
    SearchSpace,
    ordering_holds,
    residual,
    search,
)
from scenario_runner.sweep import Sweep


def test_residual_is_the_rms_log_ratio_on_a_hand_made_case():
    assert residual(PAPER_GAMMAS) == 0.0
    # Case I a factor e too high, case III a factor e too low: sqrt((1 + 1) / 4).
    gammas = list(PAPER_GAMMAS)
    gammas[0] *= math.e
    gammas[2] /= math.e
    assert residual(gammas) == pytest.approx(math.sqrt(0.5), rel=1e-12)
    # Twice every gamma: log 2 on each case.
    assert residual([2 * g for g in PAPER_GAMMAS]) == pytest.approx(math.log(2), rel=1e-12)
    assert residual([None, *PAPER_GAMMAS[1:]]) == math.inf
    assert residual([math.nan, *PAPER_GAMMAS[1:]]) == math.inf
    with pytest.raises(ValueError, match="3 gammas for 4"):
        residual(PAPER_GAMMAS[:3])


def test_ordering_is_strictly_decreasing():
    assert ordering_holds(PAPER_GAMMAS)
    assert not ordering_holds([8.347, 8.811, 3.656, 3.379])  # the stack's: II > I
    assert not ordering_holds([4.0, 3.0, 3.0, 1.0])
    assert not ordering_holds([4.0, None, 2.0, 1.0])


def test_space_maps_the_unit_cube_log_linearly():
    values = SPACE.values(np.array([0.5, 0.5, 0.5, 0.5]))
    assert values["inverter_inductance"] == pytest.approx(1e-3)
    assert values["capacitance"] == pytest.approx(1e-5)
    assert values["load_resistance"] == pytest.approx(10.0)
    assert len(SPACE.grid(3)) == 81
    assert sorted({g["capacitance"] for g in SPACE.grid(2)}) == pytest.approx([1e-6, 1e-4])
    with pytest.raises(ValueError, match="need 0 < low < high"):
        SearchSpace(("a",), (1.0,), (1.0,))


#: The planted optimum of the synthetic objective, in the unit cube.
PLANTED = np.array([0.31, 0.72, 0.55, 0.18])
SYNTHETIC = SearchSpace(("a", "b", "c", "d"), (1.0, 1e-6, 1e-4, 1.0), (100.0, 1e-4, 1e-2, 100.0))


def synthetic(point, seed):
    """A cheap objective with its minimum (0) at PLANTED; a plateau far from it, where the
    grid must get the search started."""
    distance = float(np.linalg.norm(SYNTHETIC.unit(point["values"]) - PLANTED))
    offset = point["offset"]
    return {"status": "ok", "residual": offset + distance, "gammas": [1.0, 1.0, 1.0, 1.0]}


def test_the_search_finds_a_planted_optimum_through_grid_and_nelder_mead():
    contexts = [{"offset": 0.0}, {"offset": 1.0}]
    with Sweep(workers=0) as sweep:
        out = search(
            synthetic,
            SYNTHETIC,
            contexts,
            SearchPlan(levels=3, n_refine=2, max_evaluations=150),
            sweep,
            log=lambda text: None,
        )
    assert [o["context"] for o in out] == contexts
    for entry, context in zip(out, contexts, strict=True):
        assert len(entry["grid"]) == 81 and len(entry["refined"]) == 2
        best = entry["best"]
        assert best["found_by"] == "nelder-mead"
        grid_best = min(g["record"]["residual"] for g in entry["grid"])
        assert best["residual"] < grid_best / 10 + context["offset"]
        assert np.allclose(SYNTHETIC.unit(best["values"]), PLANTED, atol=0.01)
        assert best["residual"] == pytest.approx(context["offset"], abs=0.01)


def test_command_quick_output_on_a_tiny_grid(tmp_path, monkeypatch):
    # One plant per formulation (the centre of the ranges) and three Nelder-Mead evaluations.
    monkeypatch.setattr(paper_plant, "QUICK", SearchPlan(levels=1, n_refine=1, max_evaluations=3))
    code = paper_plant.main(["--quick", "--output", str(tmp_path), "--workers", "0"])
    assert code == 0
    data = json.loads((tmp_path / "paper_plant.json").read_text())
    assert data["paper_gammas"] == list(PAPER_GAMMAS)
    assert data["plan"]["grid_points_per_formulation"] == 1
    assert [s["formulation"] for s in data["searches"]] == ["physical", "paper"]
    for s in data["searches"]:
        record = s["best"]["record"]
        assert set(s["best"]["values"]) == set(SPACE.names)
        assert len(record["gammas"]) == 4 and all(g > 0 for g in record["gammas"])
        assert s["best"]["residual"] == pytest.approx(residual(record["gammas"]), rel=1e-12)
        assert len(record["bandwidth_ratio"]) == 4 and len(record["ratio_k3"]) == 4
        assert s["best"]["residual"] <= s["grid"][0]["record"]["residual"]
        assert s["refined"] and s["refined"][0]["evaluations"] >= 1
        assert {"ordering_count", "case_i_above_ii_count", "best_ordered"} <= set(s)
    text = (tmp_path / "paper_plant.md").read_text()
    assert "## Findings" in text and "best fit" in text and "bandwidth ratios" in text
    assert (tmp_path / "figures" / "residual_slices.png").stat().st_size > 0
    # A rerun is answered from the cache (the grid point and the Nelder-Mead run).
    again = tmp_path / "again"
    cache = str(tmp_path / "cache")
    code = paper_plant.main(["--quick", "--output", str(again), "--workers", "0", "--cache", cache])
    rerun = json.loads((again / "paper_plant.json").read_text())
    assert code == 0 and rerun["searches"][0]["best"] == data["searches"][0]["best"]
