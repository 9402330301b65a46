"""The controllers' design cache: a hit skips the synthesis and says so, a changed
configuration synthesizes, and a corrupt or stale entry is ignored with the reason."""

from __future__ import annotations

import dataclasses
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
from ros_helpers import wait_until

from hinf_controller import design_cache
from hinf_controller.config import ControllerConfig
from inverter_plant import result_cache
from inverter_plant.result_cache import CACHE_ENV


@pytest.fixture(scope="module")
def config() -> ControllerConfig:
    return ControllerConfig()


@pytest.fixture(scope="module")
def stored(tmp_path_factory, config):
    """A cache folder holding `config`'s design, and the record the miss returned."""
    folder = tmp_path_factory.mktemp("design-cache")
    record, _ = design_cache.cached_design(config, folder=folder)
    return folder, record


def test_a_miss_synthesizes_and_stores_the_verified_design(stored, config):
    folder, record = stored
    assert record.source == "synthesis"
    assert record.cache_note == f"synthesized and kept in the design cache ({folder})"
    assert result_cache.entry_path(folder, design_cache.design_key(config)).is_file()
    summary = record.summary
    # The verification figures travel with the matrices.
    assert summary["discrete_stable"] is True and summary["discrete_spectral_radius"] < 1
    assert summary["gamma"] > 1 and summary["true_norm"] <= summary["gamma"]
    assert summary["norm_ab13dd"] == pytest.approx(summary["norm_sweep"], rel=1e-3)
    assert record.continuous is not None and record.continuous["A"].shape[0] > 0


def test_a_hit_is_the_same_design_read_without_synthesis(stored, config):
    folder, first = stored
    record, seconds = design_cache.cached_design(config, folder=folder)
    assert record.source == "cache" and "read from the design cache" in record.cache_note
    assert record.summary == first.summary
    for name in "ABCD":
        np.testing.assert_array_equal(record.discrete[name], first.discrete[name])
    measurement = [1.0, 0.5, -0.2]
    a, b = first.discrete_controller(), record.discrete_controller()
    for _ in range(5):
        np.testing.assert_array_equal(a.step(measurement), b.step(measurement))
    assert seconds < 5.0  # no child process started (a synthesis takes a child's start-up)


def test_a_changed_configuration_synthesizes_again(stored, config):
    folder, first = stored
    changed = dataclasses.replace(config, noise_weight=2e-5)
    assert design_cache.design_key(changed) != design_cache.design_key(config)
    record, _ = design_cache.cached_design(changed, folder=folder)
    assert record.source == "synthesis"
    assert not np.array_equal(record.discrete["B"], first.discrete["B"])  # another design


def test_a_corrupt_entry_is_ignored_with_the_reason_and_replaced(tmp_path, stored, config):
    key = design_cache.design_key(config)
    path = result_cache.entry_path(tmp_path, key)
    path.write_bytes(b"not a pickle at all")
    record, problem = design_cache.lookup(config, tmp_path)
    assert record is None
    assert problem.startswith(f"design cache entry ignored: {path} is unreadable")
    record, _ = design_cache.cached_design(config, folder=tmp_path)
    assert record.source == "synthesis"
    assert record.cache_note.startswith(f"design cache entry ignored: {path} is unreadable")
    assert record.cache_note.endswith(f"synthesized and kept in the design cache ({tmp_path})")
    again, problem = design_cache.lookup(config, tmp_path)
    assert problem is None and again.source == "cache"


def test_a_stale_or_foreign_entry_is_ignored(tmp_path, stored, config):
    _, good = stored
    key = design_cache.design_key(config)
    path = result_cache.entry_path(tmp_path, key)
    other = dataclasses.replace(
        good,
        key_content={**good.key_content, "config": {**good.key_content["config"], "law": "icov"}},
    )
    result_cache.write(tmp_path, key, other)
    record, problem = design_cache.lookup(config, tmp_path)
    assert record is None and problem == (
        f"design cache entry ignored: {path} is stale (its record is of another configuration "
        "or source than its key)"
    )
    result_cache.write(tmp_path, key, dataclasses.replace(good, format=0))
    assert "not a design record of format 1" in design_cache.lookup(config, tmp_path)[1]
    result_cache.write(tmp_path, key, {"gamma": 1.5})
    assert "not a design record" in design_cache.lookup(config, tmp_path)[1]
    broken = dataclasses.replace(good, discrete={**good.discrete, "A": np.full((2, 2), np.nan)})
    result_cache.write(tmp_path, key, broken)
    assert "is not a controller" in design_cache.lookup(config, tmp_path)[1]


def test_no_cache_folder_synthesizes(monkeypatch, config):
    monkeypatch.setenv(CACHE_ENV, "none")
    assert design_cache.lookup(config) == (None, None)
    changed = dataclasses.replace(config, noise_weight=3e-5)
    record, _ = design_cache.cached_design(changed)
    assert record.source == "synthesis"
    assert record.cache_note == f"no design cache (`{CACHE_ENV}=none`): synthesized"


def test_a_hit_imports_no_python_control(stored):
    folder, _ = stored
    script = (
        "import sys\n"
        "from hinf_controller.config import ControllerConfig\n"
        "from hinf_controller.design_cache import cached_design\n"
        "record, _ = cached_design(ControllerConfig())\n"
        "record.discrete_controller(); ControllerConfig().plant_model()\n"
        "print(record.source, 'control' in sys.modules)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, CACHE_ENV: str(folder)},
        check=True,
    )
    assert done.stdout.split() == ["cache", "False"], done.stderr


def test_the_record_pickles_without_python_control_objects(stored):
    _, record = stored
    data = pickle.dumps(record)
    assert b"control.statesp" not in data and b"_rebuild_statespace" not in data


def test_the_node_says_its_design_came_from_the_cache(isolated_context, monkeypatch, tmp_path):
    """Two syntheses of one configuration: the second is read from the cache (summary, log
    and diagnostics say so); changed weights through the service synthesize again."""
    from test_ros_nodes import controller_harness, set_parameter, trigger

    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    node, harness = controller_harness(isolated_context, "events")
    try:
        success, first = trigger(harness)
        assert success, first
        assert first["design_source"] == "synthesis"
        assert first["design_cache"] == f"synthesized and kept in the design cache ({tmp_path})"
        node._active = None  # as a node started again: no design in place
        success, second = trigger(harness)
        assert success and second["design_source"] == "cache", second
        assert "read from the design cache" in second["design_cache"]
        assert second["gamma"] == first["gamma"]
        assert wait_until(lambda: harness.diagnosed("controller read from the design cache"), 5)
        assert set_parameter(node, "noise_weight", 2e-5).successful
        success, third = trigger(harness)
        assert success and third["design_source"] == "synthesis", third
        assert third["config"]["noise_weight"] == 2e-5
    finally:
        harness.close()


def test_a_hit_says_who_made_the_entry(tmp_path, stored, config):
    _, good = stored
    design_cache.store(good, config, tmp_path, made_by="the test's synthesis")
    record, _ = design_cache.lookup(config, tmp_path)
    assert record.made_by.startswith("the test's synthesis at ")
    assert f"made by {record.made_by} for the same configuration and source" in record.cache_note
    # A record that does not say (one stored before records kept it).
    key = design_cache.design_key(config)
    result_cache.write(tmp_path, key, dataclasses.replace(good, made_by=""))
    record, _ = design_cache.lookup(config, tmp_path)
    assert "made by an earlier synthesis for the same configuration" in record.cache_note


@pytest.mark.parametrize("name", [*result_cache.LIBRARIES, "typing_extensions"])
def test_a_library_version_is_the_one_importlib_metadata_reads(name):
    """From the ``.dist-info`` folder beside a package; a one-module distribution
    (typing_extensions) is not a folder, and is looked up by importlib.metadata."""
    from importlib.metadata import version

    assert result_cache.library_version(name) == version(name)
