"""The study's answer to the paper's question from the structured-ICOV and paper-plant results:
each statement chosen by a rule of ``study.rules``, driven both ways on hand-made results."""

import copy
import json

import pytest

from scenario_runner.study import rules
from scenario_runner.study.answers import companion_results, paper_question_text

PAPER = [6.2828, 4.9437, 4.566, 2.395]


def structured(free_ratio=0.62, works_at_ten=False):
    def design(ratio, imposed, gamma, works):
        return {"structure": "PI/PR", "domain": "continuous", "ratio": ratio,
                "ratio_imposed": imposed, "ratio_measured": ratio, "gamma_structured": gamma,
                "gamma_ratio_to_full_order": gamma / 3.379, "works": works,
                "margin_lower": 0.2, "margin_upper": None,
                "margin_verdict": "undecided"}  # fmt: skip

    return {
        "designs": [design(10.0, True, 12.35, works_at_ten), design(free_ratio, False, 8.05, True)],
        "full_order": {
            "continuous/physical": {
                "margin": {
                    "margin_lower": 0.174,
                    "margin_upper": 0.336,
                    "verdict": "not robustly stable",
                }  # fmt: skip
            }
        },
    }


def paper_plant(gammas, ordering_count=0, iv_ratio=0.28):
    search = {
        "formulation": "physical",
        "best": {"values": {"inverter_inductance": 1e-2}, "residual": 0.3,
                 "record": {"gammas": gammas, "bandwidth_ratio": [0.2, 0.2, 364.0, iv_ratio]}},
        "ordering_count": ordering_count,
        "evaluated_complete": 24,
    }  # fmt: skip
    return {"paper_gammas": PAPER, "searches": [search, {**copy.deepcopy(search),
                                                          "formulation": "paper"}]}  # fmt: skip


def test_paper_fit_rule_both_ways():
    assert rules.paper_fit(PAPER, PAPER) == "reproduces"
    assert rules.paper_fit([g * 1.09 for g in PAPER], PAPER) == "reproduces"
    assert rules.paper_fit([PAPER[0] * 1.11, *PAPER[1:]], PAPER) == "does not reproduce"
    assert rules.paper_fit([None, *PAPER[1:]], PAPER) == "does not reproduce"


@pytest.mark.parametrize(
    ("ratio", "phrase"),
    [(0.62, "below 1: the inner loop slower"), (0.05, "far below 1"), (3.0, "not below 1")],
)
def test_the_structured_optimum_sentence_follows_its_ratio(ratio, phrase):
    (line,) = paper_question_text({"structured_icov": structured(ratio)})
    assert f"picks omega_i/omega_v = {ratio:.3g}, {phrase}" in line
    assert "costs 53 % more gamma, and that design's Table I run does not work" in line
    assert "the full-order design [0.174, 0.336] (not robustly stable)" in line
    (line,) = paper_question_text({"structured_icov": structured(ratio, works_at_ten=True)})
    assert "Table I run works" in line


def test_the_paper_plant_sentence_follows_its_numbers():
    far = [8.61, 5.35, 6.61, 3.1]
    (line,) = paper_question_text({"paper_plant": paper_plant(far)})
    assert "both formulations" in line and "does not reproduce the paper's gammas" in line
    assert "holds at none of the 24 plants" in line and "is not of the paper's order" in line
    near = [g * 1.05 for g in PAPER]
    (line,) = paper_question_text({"paper_plant": paper_plant(near, 2, 900.0)})
    assert "and reproduces the paper's gammas" in line
    assert "holds at 2 of 24 plants" in line and "matches the paper's ~1e3" in line
    different = paper_plant(far)
    different["searches"][1]["best"]["record"]["gammas"] = near
    lines = paper_question_text({"paper_plant": different})
    assert len(lines) == 2 and "(`paper_plant`, paper)" in lines[1]


def test_companions_are_read_beside_the_study(tmp_path):
    assert companion_results(tmp_path) == {}
    assert paper_question_text({}) == []
    (tmp_path / "paper_plant").mkdir()
    (tmp_path / "paper_plant" / "paper_plant.json").write_text(json.dumps(paper_plant(PAPER)))
    assert set(companion_results(tmp_path)) == {"paper_plant"}
