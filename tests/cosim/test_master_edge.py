"""The master's edge cases on the C test FMUs of tests/cfmu/blocks.c (built by
tests/cfmu_builder.py, see tests/cosim/test_edge_blocks.py): an FMU that ends the simulation
(terminate, Stair-like: fmi2Discard with fmi2Terminated), the last sample of an output interval
that does not divide the run (counter), and Jacobi sampling with direct feedthrough against
libcosim (feedthrough). Every run is made with the compiled stepper and with the Python one
(``SBW_MASTER_LOOP``; tests/cosim/test_steppers.py compares the two bit for bit). The semantics
are those of sim_harness/cosim/master.py's docstring.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import fmpy
import numpy as np
import pytest
from cfmu_builder import BUILDABLE

from sim_harness.cosim.master import Component, Connection, simulate, simulate_system

pytestmark = BUILDABLE


# --- 1. an FMU that ends the simulation ---------------------------------------------------

def test_an_fmu_that_asks_to_end_the_simulation_stops_the_run_cleanly_with_its_last_sample(fmus, loop):
    """Stair-like: fmi2DoStep(8.8, 0.2) returns fmi2Discard with fmi2Terminated true at t = 9 s
    (counter 10 = counter_max). The run is complete, ends with the sample at 9 s, and equals
    fmpy's (which records at fmi2LastSuccessfulTime and stops)."""
    result = simulate([Component("stair", fmus["terminate"])], [], 10.0, 0.2, None)
    assert result.complete and result.error is None
    stopped = result.metadata["stopped"]
    assert stopped["component"] == "stair" and stopped["time"] == 9.0
    assert stopped["message"].startswith("stopped by the FMU at t = 9 s: stair")
    assert result.metadata["complete"] is True and result.metadata["rows"] == 46
    t, counter = result.columns["time"], result.columns["stair.counter"]
    assert t[-1] == 9.0 and counter[-1] == 10
    reference = fmpy.simulate_fmu(str(fmus["terminate"]))  # the same DefaultExperiment: 10 s, 0.2 s
    np.testing.assert_allclose(t, reference["time"], rtol=0.0, atol=1e-12)
    assert counter.tolist() == reference["counter"].tolist()
    assert not any("is not allowed" in line for line in result.log), result.log  # fmi2Terminate accepted


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("order", [("ramp", "stair"), ("stair", "ramp")])
def test_a_stop_inside_a_step_ends_the_record_at_the_fmus_time(fmus, loop, algorithm, order):
    """Events every 0.25 s, counter_max 3: the FMU stops at 0.5 s, inside the step 0.4 -> 0.6.
    The other FMUs complete that step (the ramp is at 0.6 s in the last row); the last sample is
    at the stopped FMU's fmi2LastSuccessfulTime, 0.5 s."""
    components = {"ramp": Component("ramp", fmus["ramp"], {"slope": 2.0}),
                  "stair": Component("stair", fmus["terminate"], {"period": 0.25, "counter_max": 3})}
    result = simulate([components[n] for n in order], [], 2.0, 0.2, ["ramp.y", "stair.counter"],
                      algorithm=algorithm)
    assert result.complete and result.error is None
    assert result.columns["time"].tolist() == [0.0, 0.2, 0.4, 0.5]
    assert result.columns["stair.counter"].tolist() == [1, 1, 2, 3]
    np.testing.assert_allclose(result.columns["ramp.y"], [0.0, 0.4, 0.8, 1.2], rtol=0.0, atol=1e-15)
    assert result.metadata["stopped"]["time"] == 0.5
    assert "in the step from t = 0.4 s" in result.metadata["stopped"]["message"]


def test_an_fmu_stopping_feeds_the_fmus_after_it_in_its_last_step(fmus, loop):
    """Gauss-Seidel: the counter after the stair still takes its input and steps in the last step."""
    components = [Component("stair", fmus["terminate"], {"counter_max": 3}),
                  Component("sum", fmus["counter"])]
    result = simulate(components, [Connection("stair", "counter", "sum", "increment")], 5.0, 0.5, None)
    assert result.complete and result.metadata["stopped"]["time"] == 2.0
    # stair.counter: 1 1 2 2 3 at t = 0 .. 2; sum adds the stair's count after each of its steps
    assert result.columns["stair.counter"].tolist() == [1, 1, 2, 2, 3]
    assert result.columns["sum.count"].tolist() == [0, 1, 3, 5, 8]


def test_a_discard_without_terminated_is_still_a_failure(fmus, loop):
    result = simulate([Component("stair", fmus["terminate"], {"ask_to_terminate": False})], [], 10.0, 0.2, None)
    assert result.complete is False
    assert "in the step from t = 8.8 s: stair: fmi2DoStep failed with status 2 (discard)" in result.error
    assert "the step is discarded" in result.error  # the FMU's [DISCARD] message
    assert result.columns["time"][-1] == pytest.approx(8.8) and result.metadata.get("stopped") is None


# --- 4. the last sample ---------------------------------------------------------------------

@pytest.mark.parametrize(("output_interval", "times"), [
    (0.3, [0.0, 0.3, 0.6, 0.9, 1.0]),  # 1 s is not a multiple of 0.3 s: the stop time is the last sample
    (0.5, [0.0, 0.5, 1.0]),
    (2.0, [0.0, 1.0]),  # longer than the run
])
def test_the_stop_time_is_always_the_last_sample(fmus, loop, output_interval, times):
    result = simulate([Component("c", fmus["counter"])], [], 1.0, 0.1, None, output_interval=output_interval)
    assert result.complete
    np.testing.assert_allclose(result.columns["time"], times, rtol=0.0, atol=1e-15)
    assert result.columns["time"][-1] == 1.0
    assert result.columns["c.count"].tolist() == [round(t / 0.1) for t in times]


# --- 6. Jacobi sampling with direct feedthrough, against libcosim ---------------------------

SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription version="1.0" name="feedthrough"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues">
  <ssd:System name="feedthrough">
    <ssd:Elements>
      <ssd:Component name="ramp" source="ramp.fmu">
        <ssd:Connectors><ssd:Connector name="y" kind="output"><ssc:Real unit="1"/></ssd:Connector></ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="ramp"><ssv:Parameters>
            <ssv:Parameter name="slope"><ssv:Real value="2.0"/></ssv:Parameter>
            <ssv:Parameter name="offset"><ssv:Real value="0.5"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="ft" source="feedthrough.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real unit="1"/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real unit="1"/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="ft"><ssv:Parameters>
            <ssv:Parameter name="k"><ssv:Real value="-3.0"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="lag" source="first_order.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real unit="1"/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real unit="1"/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="lag"><ssv:Parameters>
            <ssv:Parameter name="tau"><ssv:Real value="0.2"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="ramp" startConnector="y" endElement="ft" endConnector="u"/>
      <ssd:Connection startElement="ft" startConnector="y" endElement="lag" endConnector="u"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:Units><ssc:Unit name="1"><ssc:BaseUnit/></ssc:Unit></ssd:Units>
  <ssd:DefaultExperiment startTime="0.0" stopTime="1.0"/>
</ssd:SystemStructureDescription>
"""
FT_RECORD = ("ramp.y", "ft.y", "lag.y")


@pytest.fixture(scope="module")
def ft_ssd(fmus, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("ft_ssd")
    for kind in ("ramp", "feedthrough", "first_order"):
        shutil.copy2(fmus[kind], folder / fmus[kind].name)
    path = folder / "feedthrough.ssd"
    path.write_text(SSD, encoding="utf-8")
    return path


def run_ssd(ssd: Path, algorithm: str, **kwargs):
    from sim_harness.cosim.ssp import load_system

    with load_system(ssd) as system:
        result = simulate_system(system, 1.0, 0.01, record=list(FT_RECORD), algorithm=algorithm, **kwargs)
    assert result.complete, result.error
    return result.columns


def test_jacobi_samples_the_values_the_connections_carry_as_libcosim_does(ft_ssd, loop):
    """ramp -> ft (y = k u at once) -> lag. Jacobi samples every FMU's outputs after all have
    stepped and before the connections transfer (libcosim's observer does the same), so the
    feedthrough's sample at t_{n+1} is k r(t_n): one step of delay per connection, as for every
    other block. Agreement with libcosim within 1e-9 (measured: at most a few ulps, from
    libcosim's nanosecond time points)."""
    pytest.importorskip("libcosimpy")
    from sim_harness.cosim.libcosim import run_libcosim

    ours = run_ssd(ft_ssd, "jacobi")
    theirs = run_libcosim(ft_ssd, 1.0, 0.01, FT_RECORD, worker_threads=0)
    assert theirs["time"].shape == ours["time"].shape == (101,)
    for name in FT_RECORD:
        assert np.max(np.abs(theirs[name] - ours[name])) <= 1e-9, name
    t = ours["time"]
    r = 2.0 * t + 0.5
    np.testing.assert_allclose(ours["ft.y"][1:], -3.0 * r[:-1], rtol=0.0, atol=1e-12)  # k r(t_n) at t_{n+1}
    assert ours["ft.y"][0] == -3.0 * r[0]


def test_gauss_seidel_samples_a_feedthrough_without_delay(ft_ssd, loop):
    ours = run_ssd(ft_ssd, "gauss-seidel")
    r = 2.0 * ours["time"] + 0.5
    np.testing.assert_allclose(ours["ft.y"], -3.0 * r, rtol=0.0, atol=1e-12)


def test_jacobi_with_an_output_interval_samples_the_same_values(ft_ssd, loop):
    every = run_ssd(ft_ssd, "jacobi")
    sparse = run_ssd(ft_ssd, "jacobi", output_interval=0.05)
    for name in ("time", *FT_RECORD):
        assert sparse[name].tolist() == every[name][::5].tolist(), name

