"""From configuration to design to closed-loop run: validation, the design chain, in-process runs
against analytic steady states, recordings, metrics, the process guard and experiment files.

Expected values are derived analytically (circuit equations, step-response formulas) or
computed independently of the code under test (python-control's own feedback interconnection,
the discrete controller's DC gain); none is copied from a run.
"""

import copy
import json
import math
import multiprocessing
import operator
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import control as ct
import numpy as np
import pytest
import yaml

from hinf_controller import guard
from hinf_controller.config import ConfigError, ControllerConfig
from hinf_controller.design import DesignError, design_controller, design_controller_guarded
from hinf_controller.guard import (
    ComputationFailed,
    ComputationTimeout,
    GuardedProcess,
    call_with_timeout,
)
from inverter_plant.blas_threads import BLAS_THREADS_ENV
from scenario_runner.closed_loop import Recording, simulate
from scenario_runner.experiment import (
    EXPERIMENTS_DIR,
    ExperimentError,
    experiment_from_mapping,
    experiment_names,
    load_experiment,
)
from scenario_runner.metrics import segment_metrics

CASE_IV = ControllerConfig()  # the defaults are the paper's Table II case IV


def experiment_file(name: str) -> dict:
    return yaml.safe_load((EXPERIMENTS_DIR / f"{name}.yaml").read_text())


@pytest.fixture(scope="module")
def case_iv():
    """The shipped grid-forming case IV experiment, its design and one run of it."""
    experiment = load_experiment("grid_forming_case_iv")
    design = design_controller(experiment.controller)
    return experiment, design, simulate(experiment, design)


# --- ControllerConfig ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "field", "detail"),
    [
        ({"law": "lqr"}, "law", "lqr"),
        ({"noise_weight": -1e-5}, "noise_weight", "-1e-05"),
        ({"sensitivity_weight": "s+1"}, "sensitivity_weight", "Ws"),
        ({"control_weight": "1/(s-10)"}, "control_weight", "Wu"),
        ({"law": "pi"}, "law", "l_filter"),  # the PI is for the L filter, not grid_forming
        ({"law": "icov", "plant": "l_filter"}, "law", "grid_forming"),
        (
            {"plant": "l_filter", "plant_parameters": {"inductance": -2e-3}},
            "plant_parameters",
            "inductance",
        ),
        ({"plant_parameters": {"capacitance": 0.0}}, "plant_parameters", "capacitance"),
        # An L-filter parameter given to the LCL plant.
        ({"plant_parameters": {"inductance": 2e-3}}, "plant_parameters", "inductance"),
        ({"gamma_backoff": 0.9}, "gamma_backoff", ">= 1"),
        ({"computation_delay_samples": 1.5}, "computation_delay_samples", "integer"),
        ({"synthesis_timeout": 0}, "synthesis_timeout", "positive"),
        ({"discretization": "euler"}, "discretization", "tustin"),
    ],
)
def test_bad_controller_settings_are_refused_with_the_field_named(changes, field, detail):
    with pytest.raises(ConfigError) as caught:
        ControllerConfig(**changes)
    message = str(caught.value)
    assert message.startswith(f"{field}:")
    assert detail in message


def test_improper_weight_message_names_the_field_and_the_weight():
    with pytest.raises(ConfigError) as caught:
        ControllerConfig(sensitivity_weight="s+1")
    assert "sensitivity_weight" in str(caught.value) and "Ws" in str(caught.value)
    assert "proper" in str(caught.value)


def test_from_mapping_refuses_unknown_keys_by_name():
    with pytest.raises(ConfigError, match="unknown controller setting.*noise_wieght"):
        ControllerConfig.from_mapping({"law": "hinf", "noise_wieght": 1e-5})
    config = ControllerConfig.from_mapping({"law": "icov", "icov_omega_v": 900.0})
    assert config.law == "icov" and config.icov_omega_v == 900.0


def test_replace_validates_and_leaves_the_original_alone():
    changed = CASE_IV.replace(noise_weight=1e-4)
    assert changed.noise_weight == 1e-4 and CASE_IV.noise_weight == 1e-5
    assert changed.replace(noise_weight=1e-5) == CASE_IV
    with pytest.raises(ConfigError, match="^noise_weight:"):
        CASE_IV.replace(noise_weight=-1.0)
    with pytest.raises(ConfigError, match="unknown controller setting"):
        CASE_IV.replace(bandwidth=3.0)
    # The mapping form round-trips every field.
    assert ControllerConfig.from_mapping(json.loads(json.dumps(CASE_IV.as_dict()))) == CASE_IV


# --- design_controller -----------------------------------------------------------------------


def independent_loop_checks(config: ControllerConfig, design):
    """Continuous and discrete (one-sample delay) loops built with python-control alone."""
    model = config.plant_model()
    n_u, n_y = len(model.control_inputs), len(model.measurements)
    plant = ct.ss(
        model.system.A,
        model.system.B[:, :n_u],
        model.system.C[:n_y],
        model.system.D[:n_y, :n_u],
    )
    K, Kd = design.continuous, design.discrete
    continuous = ct.feedback(plant, ct.ss(K.A, K.B, K.C, K.D), sign=1)
    ts = config.sample_time
    delay = ct.ss(ct.tf([1], [1, 0], ts))  # the control is applied one sample later
    assert n_u == 1
    controller_d = ct.ss(Kd.A, Kd.B, Kd.C, Kd.D, ts)
    discrete = ct.feedback(ct.c2d(plant, ts, "zoh"), delay * controller_d, sign=1)
    return continuous.poles(), np.abs(discrete.poles()).max()


@pytest.mark.parametrize(
    "config",
    [
        ControllerConfig(law="pi", plant="l_filter"),
        ControllerConfig(law="icov"),
        CASE_IV,
    ],
    ids=["pi-l_filter", "icov-grid_forming", "hinf-case_iv"],
)
def test_design_of_each_law_is_stable_and_reports_what_a_user_needs(config):
    design = design_controller(config)
    assert design.continuous_stable and design.discrete_stable
    poles, radius = independent_loop_checks(config, design)
    assert np.all(poles.real < 0)
    assert radius < 1
    assert design.discrete_spectral_radius == pytest.approx(radius, rel=1e-6)
    assert design.discrete.dt == config.sample_time

    summary = design.summary()
    assert json.loads(json.dumps(summary)) == summary
    assert summary["law"] == config.law and summary["plant"] == config.plant
    assert summary["continuous_stable"] is True and summary["discrete_stable"] is True
    assert summary["computation_delay_samples"] == 1
    assert summary["sample_time"] == config.sample_time
    assert summary["controller_order"] == design.continuous.nstates
    assert summary["discrete_order"] == design.discrete.nstates
    if config.law == "hinf":
        assert math.isfinite(summary["gamma"]) and summary["gamma"] > 0
        assert summary["true_norm"] <= summary["gamma"] * 1.01
        assert summary["gamma"] >= summary["gamma_sb10ad"]
    else:
        assert "gamma" not in summary
    if config.plant == "grid_forming":
        assert summary["omega_i"] > 0 and summary["omega_v"] > 0
        assert summary["bandwidth_ratio"] == pytest.approx(
            summary["omega_i"] / summary["omega_v"], rel=1e-12
        )
    else:
        assert "omega_i" not in summary
    if config.law == "pi":
        # Kp = w_bw L, Ki = w_bw R on the continuous side.
        parameters = config.parameters
        assert design.continuous.D[0, 0] == pytest.approx(
            config.pi_bandwidth * parameters.inductance, rel=1e-12
        )


def test_summary_is_strict_json():
    json.dumps(design_controller(ControllerConfig(law="icov")).summary(), allow_nan=False)


# --- DC L filter: the closed loop against its analytic steady state --------------------------


DC_EVENTS = [  # (time, i_ref, v_ac) at the start of each segment
    (0.0, 5.0, 0.0),
    (0.25, 10.0, 0.0),
    (0.5, 10.0, 120.0),
]
DC_END = 0.75


def short_dc_experiment(name: str):
    """A shipped DC experiment with its 30 s timeline shortened to three 0.25 s segments
    (the loops settle with a 10 ms time constant: the transient left is below 1e-10)."""
    content = copy.deepcopy(experiment_file(name))
    content["timeline"] = {
        "end_time": DC_END,
        "events": [
            {"time": 0.0, "signal": "i_ref", "amplitude": 5.0},
            {"time": 0.25, "signal": "i_ref", "amplitude": 10.0},
            {"time": 0.5, "signal": "v_ac", "amplitude": 120.0},
        ],
    }
    return experiment_from_mapping(content, f"{name} (shortened)")


def segment_end_rows(experiment):
    """Index of each segment's last sample."""
    starts = sorted({step.sample for step in experiment.timeline.steps})
    return [s - 1 for s in starts[1:]] + [experiment.timeline.end_sample]


def test_pi_integral_action_leaves_no_error_at_the_end_of_each_segment():
    experiment = short_dc_experiment("dc_l_filter_pi")
    assert experiment.controller.law == "pi"
    recording = simulate(experiment, design_controller(experiment.controller))
    assert recording.trip_reason is None
    assert len(recording.time) == experiment.timeline.end_sample + 1
    error = recording.column("i_err")
    np.testing.assert_array_equal(error, recording.column("i_ref") - recording.column("i"))
    for row, (_, i_ref, v_ac) in zip(segment_end_rows(experiment), DC_EVENTS, strict=True):
        assert recording.column("i_ref")[row] == i_ref
        assert recording.column("v_ac")[row] == v_ac
        assert abs(error[row]) < 1e-6 * i_ref
        # At DC v_inv = v_ac + R i.
        resistance = experiment.controller.parameters.resistance
        assert recording.column("v_inv")[row] == pytest.approx(v_ac + resistance * i_ref, rel=1e-6)


def test_first_order_hinf_steady_state_error_is_the_dc_gain_prediction():
    experiment = short_dc_experiment("dc_l_filter_hinf_first_order")
    design = design_controller(experiment.controller)
    Kd = design.discrete
    # The controller's DC gain, K(z = 1) = C (I - A)^-1 B + D.
    k1 = float((Kd.C @ np.linalg.solve(np.eye(Kd.nstates) - Kd.A, Kd.B) + Kd.D)[0, 0])
    assert math.isfinite(k1) and k1 > 0  # no integrator: Ws1 has its pole at eps w_b
    resistance = experiment.controller.parameters.resistance
    recording = simulate(experiment, design)
    assert recording.trip_reason is None
    error = recording.column("i_err")
    for row, (_, i_ref, v_ac) in zip(segment_end_rows(experiment), DC_EVENTS, strict=True):
        # 0 = K(1) e - v_ac - R i with i = i_ref - e.
        expected = (resistance * i_ref + v_ac) / (resistance + k1)
        assert error[row] == pytest.approx(expected, rel=1e-6)


# --- grid-forming case IV in process ---------------------------------------------------------


def test_case_iv_run_tracks_the_voltage_in_every_segment(case_iv):
    experiment, _, recording = case_iv
    assert recording.trip_reason is None
    assert len(recording.time) == experiment.timeline.end_sample + 1
    fs = 1 / experiment.sample_time
    cycle = round(fs / 60.0)
    starts = [step.sample for step in experiment.timeline.steps]
    ends = starts[1:] + [experiment.timeline.end_sample + 1]
    v_ref, v = recording.column("v_ref"), recording.column("v")
    amplitude = {}
    for step in experiment.timeline.steps:
        if step.signal == "v_ref":
            amplitude[step.sample] = step.amplitude
    level = None
    for start, end in zip(starts, ends, strict=True):
        level = amplitude.get(start, level)
        window = slice(end - cycle, end)
        error_rms = math.sqrt(np.mean((v_ref[window] - v[window]) ** 2))
        assert error_rms < 0.02 * level / math.sqrt(2), (start, error_rms)


def test_simulate_is_deterministic(case_iv):
    experiment, design, recording = case_iv
    again = simulate(experiment, design)
    assert again.names == recording.names
    assert again.data.tobytes() == recording.data.tobytes()


def test_recording_csv_round_trip_is_exact(case_iv, tmp_path):
    recording = case_iv[2]
    path = tmp_path / "run.csv"
    recording.to_csv(path)
    back = Recording.from_csv(path, trip_reason="kept")
    assert back.names == recording.names and back.trip_reason == "kept"
    assert back.data.dtype == np.float64
    assert back.data.tobytes() == recording.data.tobytes()

    awkward = np.array(
        [
            [0.1 + 0.2, -0.0, 5e-324, 1.7976931348623157e308],
            [math.pi, -1 / 3, math.inf, -math.inf],
            [1e-300, 123456789.123456789, 2.0**-1074, np.nextafter(1.0, 2.0)],
        ]
    )
    synthetic = Recording(("a", "b", "c", "d"), awkward)
    synthetic.to_csv(path)
    assert Recording.from_csv(path).data.tobytes() == awkward.tobytes()


# --- metrics on synthetic signals ------------------------------------------------------------

DT = 2.0**-12  # s: a power of two, so segment starts fall exactly on samples


def test_dc_first_order_steps_settle_in_tau_ln_band():
    tau = 0.05
    t = np.arange(int(2.0 / DT) + 1) * DT
    first = t < 1.0
    reference = np.where(first, 1.0, 3.0)
    output = np.where(first, 1 - np.exp(-t / tau), 1 + 2 * (1 - np.exp(-(t - 1.0) / tau)))
    boundaries = [(0.0, "r = 1"), (1.0, "r = 3")]
    m1, m2 = segment_metrics(t, reference, output, boundaries, 2.0, tolerance=0.02)
    assert (m1.start, m1.end, m1.event) == (0.0, 1.0, "r = 1")
    assert (m2.start, m2.end) == (1.0, 2.0)
    # Segment 1: |e| = exp(-t/tau) <= 0.02 from tau ln 50 (about 4 tau); the sampled reading
    # is the first sample at or after that.
    t_settle = tau * math.log(50)
    assert t_settle <= m1.settling_time < t_settle + DT
    assert m1.overshoot == 0.0
    assert m1.reference_level == 1.0
    assert abs(m1.steady_state_error) < 1e-6
    assert m1.peak_error == 1.0
    assert math.isnan(m1.settling_cycles)
    # Segment 2: the step is 2, |e| = 2 exp(-t'/tau), band 0.02 * 3.
    t_settle = tau * math.log(2 / 0.06)
    assert t_settle <= m2.settling_time < t_settle + DT
    assert m2.overshoot == 0.0 and m2.peak_error == 2.0


def test_dc_offset_settles_never_but_recovers():
    tau = 0.02
    t = np.arange(int(1.0 / DT) + 1) * DT
    output = 0.9 * (1 - np.exp(-t / tau))  # settles with a 10 % offset
    (m,) = segment_metrics(t, np.ones_like(t), output, [(0.0, "step")], 1.0)
    assert m.steady_state_error == pytest.approx(0.1, abs=1e-9)
    assert math.isnan(m.settling_time)
    # |e - 0.1| = 0.9 exp(-t/tau) <= 0.02.
    t_recover = tau * math.log(0.9 / 0.02)
    assert t_recover <= m.recovery_time < t_recover + DT


def test_dc_second_order_overshoot_and_settling_match_the_formulas():
    zeta, wn = 0.3, 50.0
    sigma, wd = zeta * wn, wn * math.sqrt(1 - zeta**2)
    t = np.arange(int(2.0 / DT) + 1) * DT
    # Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2).
    error = np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t))
    (m,) = segment_metrics(t, np.ones_like(t), 1 - error, [(0.0, "step")], 2.0)
    assert m.overshoot == pytest.approx(
        math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-4
    )
    # The extremes of e are at t_n = n pi / wd with |e| = exp(-sigma t_n), and |e| is below
    # the previous extreme in between: the error leaves the 2 % band for good between the last
    # extreme above it and the next one.
    n_last = math.floor(math.log(1 / 0.02) / (sigma * math.pi / wd))
    assert math.exp(-sigma * n_last * math.pi / wd) > 0.02
    assert n_last * math.pi / wd < m.settling_time <= (n_last + 1) * math.pi / wd
    assert abs(m.steady_state_error) < 1e-9


def test_ac_amplitude_error_decaying_exponentially_settles_after_the_analytic_cycles():
    f, amplitude, tau = 60.0, 150.0, 3 / 60.0  # tau: three grid cycles
    dt = 1 / (256 * f)  # 256 samples a cycle
    t = np.arange(int(1.0 / dt) + 1) * dt
    reference = amplitude * np.sin(2 * math.pi * f * t)
    output = (1 - np.exp(-t / tau)) * reference
    (m,) = segment_metrics(t, reference, output, [(0.0, "v_ref")], t[-1], frequency_hz=f)
    assert m.reference_level == pytest.approx(amplitude / math.sqrt(2), rel=1e-9)
    assert math.isnan(m.overshoot)
    assert m.steady_state_error < 1e-6 * amplitude
    # The error's envelope exp(-t/tau) reaches 2 % at tau ln 50; the cycle RMS lags it by less
    # than a cycle.
    cycles = tau * math.log(50) * f
    assert abs(m.settling_cycles - cycles) < 1
    # Closer: the RMS over [t - T, t] of A e^(-s/tau) sin is A/sqrt(2) e^(-t/tau) times
    # sqrt(tau (e^(2T/tau) - 1) / (2T)) (up to a ripple of a few %).
    T = 1 / f
    refined = tau * (math.log(50) + 0.5 * math.log(tau * (math.exp(2 * T / tau) - 1) / (2 * T)))
    assert m.settling_cycles == pytest.approx(refined * f, abs=0.1)
    assert m.settling_time == pytest.approx(m.settling_cycles / f, rel=1e-12)


# --- guard.call_with_timeout -----------------------------------------------------------------


@pytest.fixture
def started_processes(monkeypatch):
    """The Process objects call_with_timeout starts (their pid, exitcode), via its context."""
    started = []
    original = guard._context

    class RecordingContext:
        def __init__(self, context):
            self._context = context

        def __getattr__(self, name):
            return getattr(self._context, name)

        def Process(self, *args, **kwargs):  # noqa: N802 - mirrors multiprocessing's name
            process = self._context.Process(*args, **kwargs)
            started.append(process)
            return process

    monkeypatch.setattr(guard, "_context", lambda: RecordingContext(original()))
    return started


def process_gone(pid: int) -> bool:
    """No such process, or only a zombie entry left (the forkserver reaps its children)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1].startswith("Z")
    except (FileNotFoundError, IndexError):
        return True


def test_call_with_timeout_returns_the_result(started_processes):
    assert call_with_timeout(math.sqrt, (16.0,), timeout=30) == 4.0
    assert call_with_timeout(int, ("ff",), {"base": 16}, timeout=30) == 255
    assert len(started_processes) == 2
    for process in started_processes:
        assert process.pid != os.getpid()
        # Ended and reaped. (Not necessarily exit code 0: the guard kills a child that has
        # answered but not yet exited, so -SIGKILL shows up on success too.)
        assert process.exitcode is not None
        assert process_gone(process.pid)


def test_timeout_kills_the_child_and_leaves_no_process(started_processes):
    children_before = len(multiprocessing.active_children())
    call_with_timeout(math.sqrt, (1.0,), timeout=30)  # the forkserver is up before timing
    start = time.monotonic()
    with pytest.raises(ComputationTimeout, match="sleep did not finish within 1 s"):
        call_with_timeout(time.sleep, (60.0,), timeout=1.0)
    elapsed = time.monotonic() - start
    assert 1.0 <= elapsed < 1.0 + 5
    sleeper = started_processes[-1]
    assert sleeper.exitcode is not None and sleeper.exitcode < 0  # killed by a signal
    assert process_gone(sleeper.pid)
    assert len(multiprocessing.active_children()) == children_before


def test_a_niced_child_runs_niced_until_released():
    niceness = (os.PRIO_PROCESS, 0)
    base = os.getpriority(*niceness)
    with GuardedProcess(niceness=base + 7) as guarded:
        assert guarded.call(os.getpriority, niceness, timeout=30) == base + 7
        guarded.release()  # back to this process's nice value where the system allows it
        lowered = guarded.call(os.getpriority, niceness, timeout=30)
        may_lower = os.geteuid() == 0
        assert lowered == (base if may_lower else base + 7)
        guarded.release({sorted(os.sched_getaffinity(0))[0]})
        assert guarded.call(os.sched_getaffinity, (0,), timeout=30) == {
            sorted(os.sched_getaffinity(0))[0]
        }


_FORKSERVER_CPUS_SCRIPT = """
import json, os
from pathlib import Path
from hinf_controller.guard import GuardedProcess
every = os.sched_getaffinity(0)
os.sched_setaffinity(0, {min(every)})  # this process (its only thread) on one CPU
with GuardedProcess(cpus=every) as guarded:
    child = guarded.call(os.sched_getaffinity, (0,), timeout=60)
    guarded.set_cpus({max(every)})
    moved = guarded.call(os.sched_getaffinity, (0,), timeout=60)
    # The forkserver this call started: a child process of this one.
    server = [
        int(pid)
        for pid in Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").read_text().split()
        if b"forkserver" in Path(f"/proc/{pid}/cmdline").read_bytes()
    ]
    mine = os.sched_getaffinity(0)
    print(json.dumps([sorted(c) for c in (child, moved, os.sched_getaffinity(server[0]), mine)]))
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_a_guarded_child_and_its_forkserver_run_on_the_cpus_asked_for():
    """A process pinned to one CPU starts a child (and its forkserver, whose imports come first)
    on every CPU, then moves the child; the process's own CPUs are as they were."""
    every = sorted(os.sched_getaffinity(0))
    done = subprocess.run(
        [sys.executable, "-c", _FORKSERVER_CPUS_SCRIPT],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    child, moved, server, caller = json.loads(done.stdout)
    assert (child, moved, server, caller) == (every, [every[-1]], every, [every[0]])


def _start_a_sleeping_thread() -> int:
    """(In a guarded child) a thread that sleeps a minute; its thread id."""
    thread = threading.Thread(target=time.sleep, args=(60.0,), daemon=True)
    thread.start()
    return thread.native_id


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_moving_a_child_moves_and_renices_the_threads_it_has_started():
    every = sorted(os.sched_getaffinity(0))
    base = os.getpriority(os.PRIO_PROCESS, 0)
    with GuardedProcess(cpus=set(every)) as guarded:
        thread = guarded.call(_start_a_sleeping_thread, timeout=60)
        assert os.sched_getaffinity(thread) == set(every)
        assert guarded.set_cpus({every[0]}) and guarded.set_niceness(base + 3)
        assert os.sched_getaffinity(thread) == {every[0]}
        assert os.getpriority(os.PRIO_PROCESS, thread) == base + 3
        assert guarded.call(os.sched_getaffinity, (0,), timeout=30) == {every[0]}


_BLAS_THREADS_SCRIPT = """
import os
from hinf_controller.guard import GuardedProcess
with GuardedProcess() as guarded:
    print(guarded.call(os.getenv, ("OPENBLAS_NUM_THREADS",), timeout=60))
"""


@pytest.mark.parametrize(("given", "child"), [("", "1"), (None, "1"), ("3", "3")])
def test_a_guarded_child_runs_one_blas_thread_unless_told_otherwise(given, child):
    """Unset or set empty (which OpenBLAS reads as unset: a thread per core), the child's
    BLAS gets one thread; a count the user set is kept. In a fresh process, whose forkserver
    starts with the environment of that moment."""
    env = {k: v for k, v in os.environ.items() if k != BLAS_THREADS_ENV}
    if given is not None:
        env[BLAS_THREADS_ENV] = given
    done = subprocess.run(
        [sys.executable, "-c", _BLAS_THREADS_SCRIPT],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        env=env,
    )
    assert done.stdout.strip() == child


def test_a_child_that_cannot_start_is_computation_failed_and_leaves_nothing_to_stop(
    monkeypatch,
):
    def refuse(self):
        raise OSError("no more processes")

    monkeypatch.setattr(multiprocessing.context.ForkServerProcess, "start", refuse)
    with GuardedProcess() as guarded:
        with pytest.raises(ComputationFailed, match="could not start: OSError: no more") as caught:
            guarded.call(math.sqrt, (4.0,), timeout=30)
        assert caught.value.exception_type == "StartFailed"
        assert guarded.pid is None
    # __exit__ had nothing to stop (before, it asserted on a process that never started).
    monkeypatch.undo()
    with GuardedProcess() as guarded:
        assert guarded.call(math.sqrt, (4.0,), timeout=30) == 2.0


def test_an_exception_in_the_child_becomes_computation_failed_with_its_type():
    with pytest.raises(ComputationFailed, match="math domain error") as caught:
        call_with_timeout(math.sqrt, (-1.0,), timeout=30)
    assert caught.value.exception_type == "ValueError"
    with pytest.raises(ComputationFailed) as caught:
        call_with_timeout(operator.truediv, (1.0, 0.0), timeout=30)
    assert caught.value.exception_type == "ZeroDivisionError"


def test_a_child_dying_without_an_answer_is_reported():
    with pytest.raises(ComputationFailed, match="exit code 3") as caught:
        call_with_timeout(os._exit, (3,), timeout=30)
    assert caught.value.exception_type == "ProcessDied"


def test_state_space_systems_cross_the_process_boundary_intact():
    A = np.array([[-1.0, 2.0], [0.0, -30.0]])
    B = np.array([[1.0, 0.0], [0.5, 2.0]])
    C = np.array([[3.0, -1.0]])
    D = np.array([[0.25, 0.0]])
    labels = {"inputs": ["e", "i"], "outputs": ["u"], "states": ["x1", "x2"], "name": "K"}
    built = call_with_timeout(ct.ss, (A, B, C, D), labels, timeout=30)
    assert isinstance(built, ct.StateSpace)
    for got, want in zip((built.A, built.B, built.C, built.D), (A, B, C, D), strict=True):
        assert np.array_equal(got, want)
    assert built.input_labels == ["e", "i"] and built.output_labels == ["u"]
    assert built.state_labels == ["x1", "x2"] and built.name == "K"
    assert built.dt == 0
    # And as an argument: sampled in the child exactly as here.
    sampled = call_with_timeout(ct.c2d, (built, 1e-3, "zoh"), timeout=30)
    local = ct.c2d(built, 1e-3, "zoh")
    assert sampled.dt == 1e-3
    for got, want in zip(
        (sampled.A, sampled.B, sampled.C, sampled.D),
        (local.A, local.B, local.C, local.D),
        strict=True,
    ):
        assert np.array_equal(got, want)
    assert sampled.input_labels == local.input_labels and sampled.name == local.name


def test_guarded_design_reports_the_synthesis_reason():
    with pytest.raises(DesignError, match="SynthesisError") as caught:
        design_controller_guarded(CASE_IV.replace(noise_weight=0.0))
    assert "D21" in str(caught.value) and "rank" in str(caught.value)


def test_guarded_design_reports_the_time_limit():
    with pytest.raises(DesignError, match="did not finish within"):
        design_controller_guarded(CASE_IV, timeout=1e-3)


# --- experiment files ------------------------------------------------------------------------


def test_every_shipped_experiment_loads():
    names = experiment_names()
    assert len(names) == len(list(EXPERIMENTS_DIR.glob("*.yaml"))) >= 6
    for name in names:
        content = experiment_file(name)
        experiment = load_experiment(name)
        assert experiment.name == content["name"] == name
        assert experiment.controller.plant == content["plant"]["kind"]
        assert experiment.controller.law == content["controller"]["law"]
        ts = experiment.sample_time
        assert experiment.timeline.end_sample == round(content["timeline"]["end_time"] / ts)
        events = content["timeline"]["events"]
        assert len(experiment.timeline.steps) == sum("signal" in e for e in events)
        assert len(experiment.timeline.parameter_steps) == sum("parameter" in e for e in events)
        assert experiment.reference == content["metrics"]["reference"]
        assert experiment.output == content["metrics"]["output"]
        # Loading by path gives the same experiment.
        assert load_experiment(EXPERIMENTS_DIR / f"{name}.yaml").controller == experiment.controller


def write_variant(tmp_path, change) -> Path:
    content = copy.deepcopy(experiment_file("grid_forming_case_iv"))
    change(content)
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump(content))
    return path


def test_unknown_section_is_rejected_with_the_file_and_section(tmp_path):
    def change(content):
        content["controler"] = {"law": "pi"}

    path = write_variant(tmp_path, change)
    with pytest.raises(ExperimentError) as caught:
        load_experiment(path)
    assert str(caught.value).startswith(str(path))
    assert "controler" in str(caught.value)


def test_bad_event_signal_is_rejected_with_the_file_and_section(tmp_path):
    def change(content):
        content["timeline"]["events"][1]["signal"] = "v_bogus"

    path = write_variant(tmp_path, change)
    with pytest.raises(ExperimentError) as caught:
        load_experiment(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: timeline:") and "v_bogus" in message


def test_missing_end_time_is_rejected_with_the_file_and_section(tmp_path):
    def change(content):
        del content["timeline"]["end_time"]

    path = write_variant(tmp_path, change)
    with pytest.raises(ExperimentError) as caught:
        load_experiment(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: timeline:") and "end_time" in message


def test_bad_controller_setting_in_a_file_names_the_file(tmp_path):
    def change(content):
        content["controller"]["noise_weight"] = -1.0

    path = write_variant(tmp_path, change)
    with pytest.raises(ExperimentError) as caught:
        load_experiment(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: controller/plant:") and "noise_weight" in message


def test_unknown_experiment_name_lists_the_shipped_ones():
    with pytest.raises(ExperimentError, match="grid_forming_case_iv"):
        load_experiment("no_such_experiment")


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("noise_weight", True),
        ("gamma_backoff", "1.5"),
        ("gamma_backoff", None),
        ("plant_parameters", [1.0]),
        ("synthesis_timeout", False),
    ],
)
def test_config_refuses_values_of_the_wrong_type(field, value):
    with pytest.raises(ConfigError, match=field):
        ControllerConfig(**{field: value})
