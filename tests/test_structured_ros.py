"""A tuned structured ICOV design through the three ROS 2 node processes (``structured_icov
--ros``): the controller node builds the law from ``icov_gains`` and the run equals the
in-process run bit for bit.

The session has a ROS domain of its own with localhost discovery (``ros_env``); the node
processes are started and ended by pid by ``run_experiment``, every wait bounded.
"""

from __future__ import annotations

import json

import pytest
from test_structured import TUNED_PI

from scenario_runner.structured_icov import ros_run

pytestmark = [pytest.mark.ros, pytest.mark.processes]


def test_a_tuned_design_through_the_nodes_equals_the_in_process_run(ros_env, tmp_path):
    design = {"structure": "PI/PR", "domain": "continuous", "ratio": 0.615,
              "ratio_imposed": False, "gains": TUNED_PI}  # fmt: skip
    result = ros_run("grid_forming_case_iv", design, tmp_path, timeout=400.0)
    assert result["ros_status"] == "finished", result
    assert result["same_law_as_tuned"]
    assert result["rows_ros"] == result["rows_in_process"] == 10001
    assert result["equal_in_process"] and result["max_abs_difference"] == 0.0
    assert result["ros_works"] is True
    # The controller node designed the structured law, not the full-order H-infinity one.
    metrics = json.loads((tmp_path / result["report"].split("/")[-1] / "metrics.json").read_text())
    assert metrics["design"]["law"] == "icov"
    assert metrics["design"]["controller_order"] == 3
