"""The co-simulation master (sim_harness/cosim/master.py) against analytic answers, on FMUs that
this project did not write with its pythonfmu base class: plain C FMI 2.0 blocks
(tests/cfmu/blocks.c, built by tests/cfmu_builder.py with gcc once per session: tests/cosim/conftest.py).

The blocks and what the master should make of them (see the comment at the top of blocks.c):
``doStep(t, h)`` holds each input at the value set before the call and reports the output at
``t + h``. A ramp source gives ``r_n = slope t_n + offset``; a pass-through gives ``u``, a gain
``k u``, a first-order block ``y_{n+1} = k u + (y_n - k u) exp(-h / tau)``. The value set
before block B's ``doStep(t_n, h)`` is its source's output at ``t_{n+1}`` when the source is
listed before B in Gauss-Seidel order (no delay), and at ``t_n`` in Jacobi order or when the
source is listed after B (one communication step of delay per such connection).

Expected answers come from closed forms (ramp, affine-plus-geometric solutions of the
first-order recurrences) and, independently, from scipy.signal (ZOH discretisation and
dlsim), never from the master's own code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import fmpy
import numpy as np
import pytest
from cfmu_builder import BLOCKS, BUILDABLE
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu
from scipy import signal

from sim_harness.cosim.master import Component, Connection, make_callbacks, simulate

pytestmark = BUILDABLE

TOL = 1e-12  # absolute, on signals of order 1 to 10

SLOPE, OFFSET = 2.0, 0.5  # ramp: r(t) = SLOPE t + OFFSET
K_GAIN = -3.0


def ramp(t: np.ndarray, slope: float = SLOPE, offset: float = OFFSET) -> np.ndarray:
    return slope * t + offset


def delayed(x: np.ndarray, steps: int) -> np.ndarray:
    """``x`` delayed by ``steps`` samples; the first ``steps`` samples are NaN (not compared)."""
    out = np.full_like(x, np.nan)
    out[steps:] = x[: x.size - steps]
    return out


def assert_close_where_defined(actual: np.ndarray, expected: np.ndarray, tol: float = TOL) -> None:
    keep = ~np.isnan(expected)
    assert np.count_nonzero(keep) > 5
    np.testing.assert_allclose(actual[keep], expected[keep], rtol=0.0, atol=tol)


# --- the C blocks on their own ------------------------------------------------------------

@pytest.mark.parametrize("kind", sorted(BLOCKS))
def test_block_fmu_validates(fmus, kind):
    assert validate_fmu(str(fmus[kind])) == []


@pytest.mark.parametrize(("kind", "start_values", "exact"), [
    ("ramp", {"slope": 2.0, "offset": 0.5}, lambda t: 2.0 * t + 0.5),
    ("passthrough", {"u": 1.5}, lambda t: np.full_like(t, 1.5)),
    ("gain", {"u": 1.5, "k": -2.0}, lambda t: np.full_like(t, -3.0)),
    ("first_order", {"u": 2.0, "k": 1.5, "tau": 0.2}, lambda t: 3.0 * (1.0 - np.exp(-t / 0.2))),
])
def test_block_fmu_runs_alone_under_fmpy(fmus, kind, start_values, exact):
    result = fmpy.simulate_fmu(str(fmus[kind]), start_values=start_values)
    assert result["time"][-1] == pytest.approx(1.0) and result.size == 101  # the DefaultExperiment
    np.testing.assert_allclose(result["y"], exact(result["time"]), rtol=0.0, atol=TOL)


class _Host:
    """One C block instance hosted directly with fmpy, with every logger call kept."""

    def __init__(self, fmu: Path, unzipdir: Path, name: str) -> None:
        self.md = fmpy.read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str, str]] = []

        def logger(_env, _instance, status, category, message):
            self.messages.append((status, category.decode(), message.decode()))

        self.callbacks = make_callbacks(logger)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(fmpy.extract(str(fmu), str(unzipdir))),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self.callbacks)

    def get(self, name: str) -> float:
        return self.fmu.getReal([self.vr[name]])[0]

    def set(self, name: str, value: float) -> None:
        self.fmu.setReal([self.vr[name]], [value])


def test_passthrough_output_follows_its_input_only_in_initialization_mode_and_do_step(fmus, tmp_path):
    host = _Host(fmus["passthrough"], tmp_path, "pt")
    index = {v.name: i + 1 for i, v in enumerate(host.md.modelVariables)}
    md_deps = [(u.variable.name, [d.name for d in u.dependencies]) for u in host.md.outputs]
    init_deps = [(u.variable.name, [d.name for d in u.dependencies]) for u in host.md.initialUnknowns]
    assert md_deps == [("y", [])] and init_deps == [("y", ["u"])] and index["u"] > index["y"]
    try:
        host.fmu.setupExperiment(startTime=0.0)
        host.fmu.enterInitializationMode()
        host.set("u", 2.0)
        assert host.get("y") == 2.0  # InitialUnknown y depends on u
        host.fmu.exitInitializationMode()
        host.set("u", 5.0)
        assert host.get("y") == 2.0  # Outputs: no direct feedthrough at a communication point
        host.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
        assert host.get("y") == 5.0 and host.get("time") == 0.1
        host.fmu.terminate()
    finally:
        host.fmu.freeInstance()
    assert host.messages == []


def test_fail_at_logs_an_error_with_category_and_returns_fmi2error(fmus, tmp_path):
    host = _Host(fmus["first_order"], tmp_path, "lag1")
    try:
        host.fmu.setupExperiment(startTime=0.0)
        host.set("fail_at", 0.25)
        host.fmu.enterInitializationMode()
        host.fmu.exitInitializationMode()
        for n in range(2):
            host.fmu.doStep(currentCommunicationPoint=n * 0.1, communicationStepSize=0.1)
        with pytest.raises(FMICallException) as info:
            host.fmu.doStep(currentCommunicationPoint=0.2, communicationStepSize=0.1)
        assert info.value.status == 3  # fmi2Error
        assert host.messages == [(3, "logStatusError", "lag1: deliberate failure at t = 0.2 s: the step to "
                                                        "0.3 s would pass fail_at = 0.25 s")]
        assert host.get("time") == pytest.approx(0.2)  # getters stay allowed in the error state
        with pytest.raises(FMICallException):  # FMI 2.0: no fmi2Terminate after fmi2Error
            host.fmu.terminate()
        assert host.messages[-1][2] == "lag1: fmi2Terminate is not allowed in state error"
    finally:
        host.fmu.freeInstance()


def test_bad_parameter_fails_initialisation_naming_it(fmus, tmp_path):
    host = _Host(fmus["first_order"], tmp_path, "lag1")
    try:
        host.fmu.setupExperiment(startTime=0.0)
        host.set("tau", -1.0)
        host.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            host.fmu.exitInitializationMode()
    finally:
        host.fmu.freeInstance()
    assert host.messages == [(3, "logStatusError", "lag1: tau = -1 s: allowed (0, inf) s")]


# --- chains in Gauss-Seidel and Jacobi order ----------------------------------------------

PT_CHAIN = [("ramp", "ramp"), ("pt1", "passthrough"), ("pt2", "passthrough"), ("gain", "gain")]
PT_LINKS = [Connection("ramp", "y", "pt1", "u"), Connection("pt1", "y", "pt2", "u"),
            Connection("pt2", "y", "gain", "u")]
PT_PARAMETERS = {"ramp": {"slope": SLOPE, "offset": OFFSET}, "gain": {"k": K_GAIN}}
PT_RECORD = ["ramp.y", "pt1.y", "pt2.y", "gain.y"]


def run_chain(fmus, blocks, links, parameters, order=None, **kwargs):
    """Simulate the chain ``blocks`` ((name, kind) in signal-flow order), listed in ``order``."""
    kinds = dict(blocks)
    names = order or [name for name, _ in blocks]
    components = [Component(n, fmus[kinds[n]], parameters.get(n, {})) for n in names]
    record = [f"{name}.y" for name, _ in blocks]
    result = simulate(components, links, kwargs.pop("stop_time", 1.0), kwargs.pop("step_size", 0.1), record,
                      **kwargs)
    assert result.complete, result.error
    return result


def test_gauss_seidel_in_signal_flow_order_passes_same_step_values(fmus):
    result = run_chain(fmus, PT_CHAIN, PT_LINKS, PT_PARAMETERS, stop_time=2.0, step_size=0.05)
    t = result.columns["time"]
    r = ramp(t)
    # row 0 holds the start-up values (see test_initial_outputs_are_consistent_with_the_connections)
    for column, expected in [("ramp.y", r), ("pt1.y", r), ("pt2.y", r), ("gain.y", K_GAIN * r)]:
        np.testing.assert_allclose(result.columns[column][1:], expected[1:], rtol=0.0, atol=TOL)
    np.testing.assert_allclose(result.columns["ramp.y"][0], r[0], rtol=0.0, atol=TOL)


def test_jacobi_delays_every_connection_by_one_step(fmus):
    result = run_chain(fmus, PT_CHAIN, PT_LINKS, PT_PARAMETERS, stop_time=2.0, step_size=0.05,
                       algorithm="jacobi")
    r = ramp(result.columns["time"])
    for steps, (column, gain) in enumerate([("ramp.y", 1.0), ("pt1.y", 1.0), ("pt2.y", 1.0), ("gain.y", K_GAIN)]):
        assert_close_where_defined(result.columns[column], gain * delayed(r, steps))


@pytest.mark.parametrize(("order", "delays"), [
    (["gain", "pt2", "pt1", "ramp"], {"pt1": 1, "pt2": 2, "gain": 3}),  # reversed: every link delayed
    (["ramp", "pt2", "pt1", "gain"], {"pt1": 0, "pt2": 1, "gain": 1}),  # pt1 -> pt2 against the order
    (["pt1", "ramp", "pt2", "gain"], {"pt1": 1, "pt2": 1, "gain": 1}),  # ramp -> pt1 against the order
    (["gain", "ramp", "pt1", "pt2"], {"pt1": 0, "pt2": 0, "gain": 1}),  # pt2 -> gain against the order
])
def test_gauss_seidel_against_signal_flow_delays_each_backward_connection(fmus, order, delays):
    result = run_chain(fmus, PT_CHAIN, PT_LINKS, PT_PARAMETERS, order=order, stop_time=2.0, step_size=0.05)
    r = ramp(result.columns["time"])
    for name, steps in delays.items():
        expected = (K_GAIN if name == "gain" else 1.0) * delayed(r, steps)
        # the first rows may still carry start-up values of delayed blocks (row 0 of every block but
        # the ramp, see test_initial_outputs_are_consistent_with_the_connections): not compared
        expected[: len(PT_CHAIN)] = np.nan
        assert_close_where_defined(result.columns[f"{name}.y"], expected)


# first-order chain: ramp -> lag1 -> lag2
FO_CHAIN = [("ramp", "ramp"), ("lag1", "first_order"), ("lag2", "first_order")]
FO_LINKS = [Connection("ramp", "y", "lag1", "u"), Connection("lag1", "y", "lag2", "u")]
K1, TAU1, Y1 = 1.5, 0.3, -0.4
K2, TAU2, Y2 = 0.8, 0.12, 0.7
FO_PARAMETERS = {"ramp": {"slope": SLOPE, "offset": OFFSET},
                 "lag1": {"k": K1, "tau": TAU1, "y_start": Y1}, "lag2": {"k": K2, "tau": TAU2, "y_start": Y2}}


@dataclass(frozen=True)
class AffineGeometric:
    """A sequence ``s_n = p n + q + sum_j c_j lam_j^n`` (n = 0, 1, ...), in closed form."""

    p: float
    q: float
    terms: tuple[tuple[float, float], ...] = ()  # (c_j, lam_j)

    def __call__(self, n: np.ndarray) -> np.ndarray:
        return self.p * n + self.q + sum(c * lam ** n for c, lam in self.terms)

    def advanced(self) -> AffineGeometric:
        """``s_{n+1}`` as a sequence in n."""
        return AffineGeometric(self.p, self.p + self.q, tuple((c * lam, lam) for c, lam in self.terms))


def first_order_closed_form(v: AffineGeometric, k: float, tau: float, h: float, y0: float) -> AffineGeometric:
    """Solve ``y_{n+1} = a y_n + (1 - a) k v_n``, ``a = exp(-h / tau)``, ``y_0 = y0`` in closed form:
    particular solutions ``alpha n + beta`` (affine part) and ``C_j lam_j^n`` (each geometric term),
    plus ``D a^n`` matching ``y_0``."""
    a = math.exp(-h / tau)
    b = (1.0 - a) * k
    alpha = b * v.p / (1.0 - a)
    beta = (b * v.q - alpha) / (1.0 - a)
    terms = [(b * c / (lam - a), lam) for c, lam in v.terms]
    d = y0 - beta - sum(c for c, _ in terms)
    return AffineGeometric(alpha, beta, (*terms, (d, a)))


def test_gauss_seidel_first_order_chain_closed_form(fmus):
    h = 0.01
    result = run_chain(fmus, FO_CHAIN, FO_LINKS, FO_PARAMETERS, stop_time=2.0, step_size=h)
    n = np.arange(result.columns["time"].size)
    r = AffineGeometric(SLOPE * h, OFFSET)  # r_n = SLOPE n h + OFFSET
    lag1 = first_order_closed_form(r.advanced(), K1, TAU1, h, Y1)  # Gauss-Seidel: v_n = r_{n+1}
    lag2 = first_order_closed_form(lag1.advanced(), K2, TAU2, h, Y2)
    np.testing.assert_allclose(result.columns["ramp.y"], r(n), rtol=0.0, atol=TOL)
    np.testing.assert_allclose(result.columns["lag1.y"], lag1(n), rtol=0.0, atol=TOL)
    np.testing.assert_allclose(result.columns["lag2.y"], lag2(n), rtol=0.0, atol=TOL)


def test_jacobi_first_order_chain_is_the_gauss_seidel_answer_delayed_by_one_step_per_connection(fmus):
    """Started at rest (ramp through 0 at t = 0, zero initial outputs), the Jacobi run is the
    Gauss-Seidel closed form delayed by one step per connection, zeros before."""
    h = 0.01
    at_rest = {"ramp": {"slope": SLOPE, "offset": 0.0}, "lag1": {"k": K1, "tau": TAU1},
               "lag2": {"k": K2, "tau": TAU2}}
    result = run_chain(fmus, FO_CHAIN, FO_LINKS, at_rest, stop_time=2.0, step_size=h, algorithm="jacobi")
    n = np.arange(result.columns["time"].size)
    r = AffineGeometric(SLOPE * h, 0.0)
    lag1 = first_order_closed_form(r.advanced(), K1, TAU1, h, 0.0)
    lag2 = first_order_closed_form(lag1.advanced(), K2, TAU2, h, 0.0)
    for steps, (column, gs) in enumerate([("lag1.y", lag1), ("lag2.y", lag2)], start=1):
        expected = np.where(n >= steps, gs(n - steps), 0.0)
        np.testing.assert_allclose(result.columns[column], expected, rtol=0.0, atol=TOL)


def zoh_first_order(k: float, tau: float, h: float, v: np.ndarray, y0: float) -> np.ndarray:
    """scipy: y' = (k v - y) / tau discretised with a zero-order hold, run on the inputs ``v_n``
    held over step n (the value set before doStep n); returns y_0 .. y_N."""
    continuous = (np.array([[-1.0 / tau]]), np.array([[k / tau]]), np.array([[1.0]]), np.array([[0.0]]))
    system = signal.cont2discrete(continuous, h, method="zoh")
    _, y, _ = signal.dlsim(system, v, x0=[y0])
    return y[:, 0]


def held_input(source: np.ndarray, algorithm: str) -> np.ndarray:
    """The value set before doStep n on a connection from samples ``source`` (n = 0 .. N):
    Gauss-Seidel in signal-flow order sets the source's output at t_{n+1}; Jacobi adds a z^-1
    and sets the one at t_n. (The last entry is held over no step: it does not matter.)"""
    if algorithm == "jacobi":
        return source
    return np.append(source[1:], source[-1])


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_first_order_chain_matches_scipy_zoh_dlsim(fmus, algorithm):
    h = 0.02
    result = run_chain(fmus, FO_CHAIN, FO_LINKS, FO_PARAMETERS, stop_time=3.0, step_size=h, algorithm=algorithm)
    r = ramp(result.columns["time"])
    lag1 = zoh_first_order(K1, TAU1, h, held_input(r, algorithm), Y1)
    lag2 = zoh_first_order(K2, TAU2, h, held_input(lag1, algorithm), Y2)
    np.testing.assert_allclose(result.columns["lag1.y"], lag1, rtol=0.0, atol=TOL)
    np.testing.assert_allclose(result.columns["lag2.y"], lag2, rtol=0.0, atol=TOL)


def test_reversed_gauss_seidel_first_order_chain_equals_jacobi(fmus):
    reversed_gs = run_chain(fmus, FO_CHAIN, FO_LINKS, FO_PARAMETERS, order=["lag2", "lag1", "ramp"])
    jacobi = run_chain(fmus, FO_CHAIN, FO_LINKS, FO_PARAMETERS, algorithm="jacobi")
    for column in jacobi.columns:
        np.testing.assert_array_equal(reversed_gs.columns[column], jacobi.columns[column])


# --- time grid and recording --------------------------------------------------------------

@pytest.mark.parametrize(("step_size", "output_interval"), [(0.01, 0.05), (0.1, 0.3), (0.02, 0.02)])
def test_output_interval_decimates_exactly(fmus, step_size, output_interval):
    every = round(output_interval / step_size)
    full = run_chain(fmus, FO_CHAIN, FO_LINKS, FO_PARAMETERS, stop_time=3.0, step_size=step_size)
    sparse = run_chain(fmus, FO_CHAIN, FO_LINKS, FO_PARAMETERS, stop_time=3.0, step_size=step_size,
                       output_interval=output_interval)
    k = np.arange(sparse.columns["time"].size)
    assert k.size == round(3.0 / output_interval) + 1
    # the recorded times are the communication points n h with n = k every (the every-step run's
    # times): equal to k output_interval up to the rounding of the two products
    np.testing.assert_array_equal(sparse.columns["time"], (k * every) * step_size)
    np.testing.assert_allclose(sparse.columns["time"], k * output_interval, rtol=4 * np.finfo(float).eps, atol=0.0)
    assert list(sparse.columns) == list(full.columns)
    for column in full.columns:
        np.testing.assert_array_equal(sparse.columns[column], full.columns[column][::every])


def test_communication_points_come_from_a_step_counter(fmus):
    slope = 3.0
    result = simulate([Component("ramp", fmus["ramp"], {"slope": slope})], [], 100.0, 0.1, ["ramp.y"])
    t, y = result.columns["time"], result.columns["ramp.y"]
    assert result.complete and t.size == 1001
    np.testing.assert_array_equal(t, np.arange(1001) * 0.1)
    assert t[-1] == 100.0
    # t += h would end at 99.9999999999986 (slope t off by 4e-12); a step counter is within ulps
    assert abs(y[-1] - slope * 100.0) <= 2 * np.spacing(slope * 100.0)
    np.testing.assert_allclose(y, slope * t, rtol=4 * np.finfo(float).eps, atol=0.0)


def test_start_time_is_passed_to_the_fmus(fmus):
    result = simulate([Component("ramp", fmus["ramp"], {"slope": SLOPE, "offset": OFFSET})], [], 4.0, 0.25,
                      ["ramp.y"], start_time=2.5)
    t = result.columns["time"]
    np.testing.assert_array_equal(t, 2.5 + np.arange(7) * 0.25)
    np.testing.assert_allclose(result.columns["ramp.y"], ramp(t), rtol=0.0, atol=TOL)


# --- an FMU that fails mid-run ------------------------------------------------------------

@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize(("failing", "fail_at", "rows", "t_fail"), [
    ("pt2", 0.35, 4, 0.3),  # steps to 0.1, 0.2, 0.3 succeed; the step 0.3 -> 0.4 fails
    ("pt2", 0.3, 4, 0.3),  # a step ending on fail_at (up to rounding) still succeeds
    ("ramp", 0.05, 1, 0.0),  # the first step fails: only the initial row
    ("gain", 0.95, 10, 0.9),
])
def test_fmu_error_stops_the_run_and_keeps_the_rows_before_it(fmus, algorithm, failing, fail_at, rows, t_fail):
    kinds = dict(PT_CHAIN)
    components = [Component(n, fmus[kinds[n]], {**PT_PARAMETERS.get(n, {}), **({"fail_at": fail_at}
                                                                              if n == failing else {})})
                  for n, _ in PT_CHAIN]
    result = simulate(components, PT_LINKS, 2.0, 0.1, PT_RECORD, algorithm=algorithm)
    assert result.complete is False
    assert result.columns["time"].size == rows
    np.testing.assert_array_equal(result.columns["time"], np.arange(rows) * 0.1)
    np.testing.assert_allclose(result.columns["ramp.y"], ramp(result.columns["time"]), rtol=0.0, atol=TOL)
    for column in PT_RECORD:
        assert result.columns[column].size == rows and not np.isnan(result.columns[column]).any()
    message = f"{failing}: deliberate failure at t = {t_fail:g} s"
    assert any(message in line and line.startswith("[ERROR]") for line in result.log), result.log
    assert result.error is not None and message in result.error


# --- what looks wrong in the master -------------------------------------------------------

@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_initial_outputs_are_consistent_with_the_connections(fmus, algorithm):
    result = run_chain(fmus, PT_CHAIN, PT_LINKS, PT_PARAMETERS, algorithm=algorithm)
    r0 = ramp(np.array(0.0))
    row0 = {column: values[0] for column, values in result.columns.items()}
    assert row0 == {"time": 0.0, "ramp.y": r0, "pt1.y": r0, "pt2.y": r0, "gain.y": K_GAIN * r0}


def test_a_failed_fmu_is_freed_without_fmi2terminate(fmus):
    result = simulate([Component("ramp", fmus["ramp"], {"fail_at": 0.25})], [], 1.0, 0.1, ["ramp.y"])
    assert not result.complete
    assert not any("fmi2Terminate is not allowed" in line for line in result.log), result.log


def test_unknown_value_reference_is_an_error_not_a_crash(fmus, tmp_path):
    host = _Host(fmus["gain"], tmp_path, "g")
    try:
        host.fmu.setupExperiment(startTime=0.0)
        host.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            host.fmu.getReal([99])
        with pytest.raises(FMICallException):
            host.fmu.getInteger([0])
    finally:
        host.fmu.freeInstance()
    assert [m for _, _, m in host.messages] == ["g: fmi2GetReal: value reference 99: allowed 0 .. 4",
                                                "g: fmi2GetInteger: value reference 0: this FMU has no variables "
                                                "of this type"]
