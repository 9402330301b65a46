"""Property-based tests (hypothesis) of what reads outside input: the weight parser, the
experiment loader and the sample-rate message codec. Every input gives a valid object or is
refused with the module's own error type and a reason; nothing else is raised, and no input
takes long (hypothesis's deadline bounds each one).

Example counts are kept small so that each property takes a few seconds.
"""

from __future__ import annotations

import copy
import math
from datetime import timedelta

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hinf_controller.weights import Weight, WeightError, parse_weight
from inverter_plant.cdr_codec import MessageError, NamedArray
from scenario_runner.experiment import (
    Experiment,
    ExperimentError,
    experiment_from_mapping,
    load_experiment,
)

FUZZ = settings(
    max_examples=150,
    database=None,
    deadline=timedelta(seconds=2),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

# --- weights -------------------------------------------------------------------------------

WEIGHT_TOKENS = [
    "s", "w_r", "pi", "1", "0", "2.5", "1e3", "1e-300", "1e308", "+", "-", "*", "/", "^",
    "**", "(", ")", " ", "9", "99", ".", "e", "x",
]  # fmt: skip


@st.composite
def weight_texts(draw):
    """Mostly well-formed pieces of the paper's notation, joined at random."""
    return "".join(draw(st.lists(st.sampled_from(WEIGHT_TOKENS), max_size=25)))


def check_weight(spec) -> None:
    try:
        weight = parse_weight("W", spec, {"w_r": 2 * math.pi * 60})
    except WeightError as exc:
        assert "'W'" in str(exc), str(exc)
        return
    assert isinstance(weight, Weight)
    assert np.all(np.isfinite(weight.num)) and np.all(np.isfinite(weight.den))
    assert len(weight.num) <= len(weight.den)  # proper


@FUZZ
@given(weight_texts())
def test_weight_parser_gives_a_weight_or_a_weight_error(text):
    check_weight(text)


@settings(FUZZ, max_examples=50)
@given(st.text(max_size=40))
def test_weight_parser_on_any_text(text):
    check_weight(text)


@FUZZ
@given(
    st.one_of(
        st.floats(),
        st.integers(),
        st.none(),
        st.booleans(),
        st.lists(st.floats(), max_size=4),
        st.tuples(st.lists(st.floats(), max_size=4), st.lists(st.floats(), max_size=4)),
        st.dictionaries(st.sampled_from(["num", "den", "x"]), st.lists(st.floats(), max_size=4)),
    )
)
def test_weight_parser_on_other_values(spec):
    check_weight(spec)


# --- experiment files ----------------------------------------------------------------------

SOURCE = load_experiment("grid_forming_case_iv").source
VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**12), max_value=10**12),
    st.floats(),
    st.text(max_size=12),
    st.lists(st.integers(max_value=10), max_size=3),
    st.dictionaries(st.text(max_size=6), st.integers(), max_size=2),
)


def paths(tree, prefix=()):
    """Every key path of a nested mapping/list."""
    found = [prefix]
    if isinstance(tree, dict):
        for key, value in tree.items():
            found += paths(value, (*prefix, key))
    elif isinstance(tree, list):
        for index, value in enumerate(tree):
            found += paths(value, (*prefix, index))
    return found


ALL_PATHS = [p for p in paths(SOURCE) if p]


@st.composite
def mutated_experiments(draw):
    """The shipped case IV file with one to three keys replaced, deleted or added."""
    content = copy.deepcopy(SOURCE)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(ALL_PATHS))
        parent = content
        try:
            for key in path[:-1]:
                parent = parent[key]
            action = draw(st.sampled_from(["replace", "delete", "add"]))
            if action == "replace":
                parent[path[-1]] = draw(VALUES)
            elif action == "delete":
                del parent[path[-1]]
            elif isinstance(parent, dict):
                parent[draw(st.text(min_size=1, max_size=8))] = draw(VALUES)
        except (KeyError, IndexError, TypeError):
            pass  # the path is gone after an earlier change
    return content


def check_experiment(content, origin="fuzzed") -> None:
    try:
        experiment = experiment_from_mapping(content, origin)
    except ExperimentError as exc:
        message = str(exc)
        assert message.startswith(f"{origin}: ") and "\n" not in message, message
        assert len(message) <= 400
        return
    assert isinstance(experiment, Experiment)
    assert experiment.timeline.end_sample >= 0


@FUZZ
@given(mutated_experiments())
def test_experiment_loader_gives_an_experiment_or_an_experiment_error(content):
    check_experiment(content)


@settings(FUZZ, max_examples=100)
@given(st.text(max_size=200))
def test_experiment_files_of_any_text(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("fuzz") / "experiment.yaml"
    path.write_text(text)
    try:
        experiment = load_experiment(path)
    except ExperimentError as exc:
        message = str(exc)
        assert message.startswith(str(path)) and "\n" not in message, message
        return
    assert isinstance(experiment, Experiment)


def test_a_mutated_file_round_trips_through_yaml(tmp_path):
    """The loader's file path and its mapping path refuse the same way."""
    content = copy.deepcopy(SOURCE)
    content["timeline"]["events"][0]["time"] = -1.0
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(content))
    with pytest.raises(ExperimentError) as caught:
        load_experiment(path)
    assert str(caught.value) == f"{path}: timeline: events[0]: event time must be >= 0, got -1.0"


# --- the sample-rate message codec ---------------------------------------------------------

CODEC = NamedArray(["v_err", "i", "i_inv"], frame_id="run-1")
VALID = CODEC.encode(7, np.array([1.0, -2.0, 3.0]), 7, 5e-5)


def check_message(data: bytes) -> None:
    try:
        found = CODEC.read(data)
    except MessageError as exc:
        assert str(exc), "a reason"
        return
    if found is None:
        return
    frame, row = found
    assert isinstance(frame, str) and row.shape == (4,) and row.dtype == np.float64
    try:
        sample = NamedArray.sample_of(row)
    except MessageError as exc:
        assert len(str(exc)) < 100, str(exc)
        return
    assert 0 <= sample <= 2**53


@FUZZ
@given(st.binary(max_size=200))
def test_codec_on_any_bytes(data):
    check_message(data)


@FUZZ
@given(
    st.lists(st.tuples(st.integers(0, len(VALID) - 1), st.integers(0, 255)), max_size=6),
    st.integers(0, len(VALID) + 16),
)
def test_codec_on_damaged_messages(changes, length):
    data = bytearray(VALID)
    for offset, value in changes:
        data[offset] = value
    data = bytes(data[:length]) + bytes(max(0, length - len(data)))
    check_message(data)


@FUZZ
@given(st.floats(), st.floats(allow_nan=True))
def test_codec_sample_index_of_any_value(index, value):
    row = CODEC.decode(CODEC.encode(0, np.array([value, value, value]), 0, 5e-5))
    row = row.copy()
    row[0] = index
    try:
        sample = NamedArray.sample_of(row)
    except MessageError as exc:
        assert len(str(exc)) < 100, str(exc)
    else:
        assert sample == index
