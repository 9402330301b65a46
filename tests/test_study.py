"""The bandwidth study core: cache, failures, bisection, parallel runs
(the sweep engine itself, on a real dask scheduler and workers: test_sweep.py)."""

import json
import math

import pytest

from hinf_controller import design
from hinf_controller.config import ControllerConfig
from scenario_runner import study
from scenario_runner.point_cache import PointCache, point_key
from scenario_runner.progress import SweepProgress
from scenario_runner.study import evaluation
from scenario_runner.study.runner import StaleCacheError

# The 10-state problem synthesizes in ~0.1 s; no Table I runs in these tests (0.6 s each).
WD_POLES = (100.0, 1000.0, 3147.0)


def line(parameter, values, name="test", **kwargs):
    return {
        name: [
            study.make_point(parameter, v, line=name, simulate_run=False, **kwargs) for v in values
        ]
    }


def without_timing(record):
    return {k: v for k, v in record.items() if k not in ("elapsed_s", "cached")}


@pytest.fixture
def synthesis_calls(monkeypatch):
    """Counts the continuous and discrete syntheses the study runs in this process."""
    calls = []
    original, original_discrete = design.synthesize, design.discrete_synthesis

    def counting(*args, **kwargs):
        calls.append("continuous")
        return original(*args, **kwargs)

    def counting_discrete(*args, **kwargs):
        calls.append("discrete")
        return original_discrete(*args, **kwargs)

    monkeypatch.setattr(design, "synthesize", counting)
    monkeypatch.setattr(design, "discrete_synthesis", counting_discrete)
    return calls


def test_a_cache_hit_recomputes_nothing_and_an_extended_sweep_only_the_new_points(
    tmp_path, synthesis_calls
):
    lines = line("wd_pole", WD_POLES[:2])
    first = study.StudyRunner(PointCache(tmp_path), workers=0).run_lines(lines)
    assert len(synthesis_calls) == 2
    assert all(r["status"] == "ok" and not r["cached"] for r in first["test"])

    again = study.StudyRunner(PointCache(tmp_path), workers=0)
    second = again.run_lines(lines)
    assert len(synthesis_calls) == 2  # nothing synthesized again
    assert again.computed == 0 and again.cache.hits == 2
    assert all(r["cached"] for r in second["test"])
    assert [without_timing(r) for r in second["test"]] == [without_timing(r) for r in first["test"]]

    extended = study.StudyRunner(PointCache(tmp_path), workers=0)
    extended.run_lines(line("wd_pole", WD_POLES))
    assert len(synthesis_calls) == 3 and extended.computed == 1


def test_the_cache_key_covers_the_full_configuration():
    a = study.make_point("wd_pole", 10.0, simulate_run=False)
    b = study.make_point("wd_pole", 10.0, simulate_run=False, config_changes={"noise_weight": 2e-5})
    c = study.make_point("wd_pole", 10.0, simulate_run=False, line="another line")
    assert a["config"] == ControllerConfig.from_mapping(a["config"]).as_dict()
    key = point_key(study.cache_identity(a))
    assert key != point_key(study.cache_identity(b))
    assert key == point_key(study.cache_identity(c))  # the line's name is not part of it
    # Keys stored before the configuration had gamma_search_start stay valid at its default.
    assert a["config"]["gamma_search_start"] == 0.0
    before = {**a, "config": {k: v for k, v in a["config"].items() if k != "gamma_search_start"}}
    assert key == point_key(study.cache_identity(before))
    seeded = study.make_point(
        "wd_pole", 10.0, simulate_run=False, config_changes={"gamma_search_start": 3.0}
    )
    assert key != point_key(study.cache_identity(seeded))


def _as_older_version(source, target, version, change=None):
    """Copy a cache as version ``version`` wrote it: ``impl_*`` names, no set check (2)."""
    for path in source.glob("*/*.json"):
        entry = json.loads(path.read_text())
        record = {
            (f"impl_{k[8:]}" if k.startswith("sampled_") else k): v
            for k, v in entry["record"].items()
            if not (version < 3 and k.startswith("set_"))
        }
        if change:
            record.update(change)
        key = point_key(entry["point"], version)
        (target / key[:2]).mkdir(parents=True, exist_ok=True)
        entry.update(key=key, version=version, record=record)
        (target / key[:2] / f"{key}.json").write_text(json.dumps(entry))


def test_records_of_an_older_cache_get_the_set_check_from_their_design_made_again(
    tmp_path, synthesis_calls, monkeypatch
):
    runs = []
    original = evaluation._simulation_fields
    monkeypatch.setattr(evaluation, "_simulation_fields", lambda *a: runs.append(a) or original(*a))
    lines = line("wd_pole", WD_POLES[1:])
    lines["test"][0] = study.make_point("wd_pole", WD_POLES[1], line="test")  # with its run
    fresh = study.StudyRunner(PointCache(tmp_path / "new"), workers=0).run_lines(lines)["test"]
    assert len(synthesis_calls) == 2 and len(runs) == 1
    assert all("set_max_spectral_radius" in r for r in fresh)
    (tmp_path / "old").mkdir()
    _as_older_version(tmp_path / "new", tmp_path / "old", 2)

    old = study.StudyRunner(PointCache(tmp_path / "old"), workers=0)
    upgraded = old.run_lines(lines)["test"]
    assert old.cache.legacy_hits == 2 and old.set_checks_added == 2
    assert len(synthesis_calls) == 4 and len(runs) == 1  # designs made again, no Table I run
    assert [without_timing(r) for r in upgraded] == [without_timing(r) for r in fresh]
    assert "sampled_bandwidth_ratio" in upgraded[0] and "cache_version" not in upgraded[0]

    again = study.StudyRunner(PointCache(tmp_path / "old"), workers=0)
    assert [without_timing(r) for r in again.run_lines(lines)["test"]] == [
        without_timing(r) for r in fresh
    ]
    assert again.cache.legacy_hits == 0 and again.set_checks_added == 0  # stored at version 5
    assert len(synthesis_calls) == 4

    # A version-3 record has the check already: renamed, nothing made again.
    (tmp_path / "v3").mkdir()
    _as_older_version(tmp_path / "new", tmp_path / "v3", 3)
    v3 = study.StudyRunner(PointCache(tmp_path / "v3"), workers=0)
    assert [without_timing(r) for r in v3.run_lines(lines)["test"]] == [
        without_timing(r) for r in fresh
    ]
    assert v3.cache.legacy_hits == 2 and v3.set_checks_added == 0 and len(synthesis_calls) == 4


def test_a_seeded_records_controller_is_made_again_to_the_bit_from_its_configuration():
    """The study seeds a point's gamma search with its neighbour's gamma; the same start in
    the configuration (what run_through_ros hands the controller node) gives the record's
    controller, bits and all, while a cold search ends elsewhere within its tolerance."""
    lines = line("wd_pole", WD_POLES[1:3])
    records = study.StudyRunner(PointCache(None), workers=0).run_lines(lines)["test"]
    record = next(r for r in records if r.get("seed_gamma"))
    remade = study.run.run_design(record, record["seed_gamma"])
    config = evaluation.seeded_config(
        ControllerConfig.from_mapping(record["config"]), record["seed_gamma"]
    )
    assert config.gamma_search_start == record["seed_gamma"] > 0
    node_design = design.design_controller(config)  # the controller node's own path
    for name in ("A", "B", "C", "D"):
        assert (getattr(node_design.discrete, name) == getattr(remade.discrete, name)).all()
    assert node_design.summary()["gamma"] == record["gamma"]
    cold = design.design_controller(ControllerConfig.from_mapping(record["config"]))
    assert cold.summary()["gamma"] == pytest.approx(record["gamma"], rel=0.02)


def test_an_older_versions_failure_is_computed_again_its_completed_points_are_read(
    tmp_path, synthesis_calls
):
    """A failure an older version recorded may be one the current code no longer makes (the
    invariant-zero check before version 5), so only completed legacy points are reused."""
    lines = line("wd_pole", WD_POLES[1:3])
    fresh = study.StudyRunner(PointCache(tmp_path / "new"), workers=0).run_lines(lines)["test"]
    assert len(synthesis_calls) == 2
    (tmp_path / "v4").mkdir()
    for k, path in enumerate(sorted((tmp_path / "new").glob("*/*.json"))):
        entry = json.loads(path.read_text())
        key = point_key(entry["point"], 4)
        if k == 0:
            entry["record"] = {"status": "failed", "reason": "SynthesisError: imaginary zeros"}
        entry.update(key=key, version=4)
        (tmp_path / "v4" / key[:2]).mkdir(exist_ok=True)
        (tmp_path / "v4" / key[:2] / f"{key}.json").write_text(json.dumps(entry))
    upgraded = study.StudyRunner(PointCache(tmp_path / "v4"), workers=0)
    records = upgraded.run_lines(lines)["test"]
    assert upgraded.cache.legacy_hits == 1 and upgraded.computed == 1
    assert len(synthesis_calls) == 3  # the failed point only
    assert [without_timing(r) for r in records] == [without_timing(r) for r in fresh]


def test_a_cached_record_its_design_does_not_reproduce_stops_the_study(tmp_path):
    lines = line("wd_pole", WD_POLES[1:2])
    fresh = study.StudyRunner(PointCache(tmp_path / "new"), workers=0).run_lines(lines)["test"]
    (tmp_path / "old").mkdir()
    _as_older_version(tmp_path / "new", tmp_path / "old", 2, {"gamma": fresh[0]["gamma"] * 1.01})
    with pytest.raises(StaleCacheError, match="differs from the record .*gamma"):
        study.StudyRunner(PointCache(tmp_path / "old"), workers=0).run_lines(lines)


def test_a_failing_point_is_recorded_with_its_reason_and_the_sweep_goes_on(tmp_path):
    name = "with a failure"
    points = [
        study.make_point("wd_pole", 100.0, line=name, simulate_run=False),
        # A strictly proper Wu: D12 = 0, which SLICOT cannot handle.
        study.make_point(
            "wd_pole",
            300.0,
            line=name,
            simulate_run=False,
            config_changes={"control_weight": "0.01/(s/100+1)"},
        ),
        study.make_point("wd_pole", 1000.0, line=name, simulate_run=False),
    ]
    records = study.StudyRunner(PointCache(tmp_path), workers=0).run_lines({name: points})[name]
    assert [r["status"] for r in records] == ["ok", "failed", "ok"]
    assert "D12" in records[1]["reason"] and "SynthesisError" in records[1]["reason"]
    # The point after the failure is seeded from the last good one.
    assert records[2]["seed_gamma"] == pytest.approx(records[0]["gamma_sb10ad"])
    # The failure is cached like any result.
    rerun = study.StudyRunner(PointCache(tmp_path), workers=0).run_lines({name: points})[name]
    assert rerun[1]["cached"] and rerun[1]["reason"] == records[1]["reason"]


@pytest.mark.parametrize("log_scale", [False, True])
@pytest.mark.parametrize("per_round", [1, 2, 3])
def test_bisection_finds_the_threshold_of_a_monotone_predicate(log_scale, per_round):
    threshold = 0.37 if not log_scale else 37.0
    good, bad = (0.0, 1.0) if not log_scale else (1.0, 1e4)
    seen = []

    def predicate(xs):
        seen.append(len(xs))
        return [x < threshold for x in xs]

    tolerance = 1e-4
    result = study.bisect_threshold(
        predicate, good, bad, tolerance, log_scale=log_scale, points_per_round=per_round
    )
    assert result.good < threshold <= result.bad
    width = math.log10(result.bad / result.good) if log_scale else result.bad - result.good
    assert width <= tolerance
    assert set(seen) == {per_round}
    # More points per round, fewer rounds.
    span = 4 if log_scale else 1
    assert result.rounds <= math.ceil(math.log(span / tolerance) / math.log(per_round + 1)) + 1
    # The bracket may also be given high-to-low (a predicate true above the threshold).
    flipped = study.bisect_threshold(
        lambda xs: [x >= threshold for x in xs], bad, good, tolerance, log_scale=log_scale
    )
    assert flipped.bad < threshold <= flipped.good


def test_bisection_on_a_real_sweep_brackets_the_stability_boundary(tmp_path):
    """The corner of Wu: at 1e3 rad/s the discretized controller is stable with the delay, at
    1e4 rad/s it is not (the continuous design ignores the delay)."""
    runner = study.StudyRunner(PointCache(tmp_path), workers=0)
    records = runner.run_lines(line("wu_corner", (1e3, 1e4)))["test"]
    assert [study.stable_as_sampled(r) for r in records] == [True, False]
    boundary = study.refine_boundary(
        runner, records[0], records[0], records[1], study.stable_as_sampled, tolerance=0.05
    )
    good, bad = boundary["good"], boundary["bad"]
    assert study.stable_as_sampled(good) and good["discrete_spectral_radius"] < 1
    assert not study.stable_as_sampled(bad) and bad["discrete_spectral_radius"] >= 1
    assert 1e3 <= good["value"] < bad["value"] <= 1e4
    assert math.log10(bad["value"] / good["value"]) <= 0.05
    # Every trial on the stable side of the final bracket is stable and vice versa.
    for trial in boundary["evaluations"]:
        expected = trial["value"] <= good["value"]
        assert study.stable_as_sampled(trial) == expected


@pytest.mark.processes
def test_a_local_dask_cluster_gives_the_serial_results():
    values = (10.0, 31.6, 100.0, 316.0, 1000.0, 3147.0, 1e4, 3.16e4)  # two chunks
    lines = line("wd_pole", values)
    serial = study.StudyRunner(None, workers=0).run_lines(lines)["test"]
    with study.StudyRunner(None, workers=2, timeout=60) as runner:
        parallel = runner.run_lines(lines)["test"]
        assert runner.sweep._cluster is not None and runner.workers == 2
    assert len(serial) == len(parallel) == len(values)
    assert [without_timing(r) for r in serial] == [without_timing(r) for r in parallel]
    # The second chunk starts without a seed, as in the serial run.
    assert serial[study.CHUNK_SIZE]["seed_gamma"] is None
    assert serial[1]["seed_gamma"] == serial[0]["gamma_sb10ad"]


def test_progress_is_quiet_when_not_a_terminal(capsys):
    progress = SweepProgress()
    progress.add(3, "x")
    progress.advance(False, False)
    progress.close()
    assert capsys.readouterr().err == ""
