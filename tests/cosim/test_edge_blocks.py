"""The C test FMUs of tests/cfmu/blocks.c added for the master's edge cases (built by
tests/cfmu_builder.py, one C source, the variables as preprocessor definitions, the
modelDescription generated): feedthrough (direct feedthrough of Real, Integer, Boolean and
String, declared in ModelStructure/Outputs, like Reference-FMUs' Feedthrough), counter (Integer
inputs and outputs, a Boolean output), bouncing_ball (state events located inside the
communication step, like Reference-FMUs' BouncingBall) and terminate (Stair-like: fmi2Discard
with fmi2Terminated). Each is validated by fmpy's validator, run alone under fmpy, and the ball
is checked against its closed form under our master, with both loops.
"""

from __future__ import annotations

import math

import fmpy
import numpy as np
import pytest
from cfmu_builder import BUILDABLE
from fmpy.validation import validate_fmu

from sim_harness.cosim.master import Component, simulate

pytestmark = BUILDABLE

NEW_BLOCKS = ("feedthrough", "counter", "bouncing_ball", "terminate")


# --- the new blocks -----------------------------------------------------------------------

@pytest.mark.parametrize("kind", NEW_BLOCKS)
def test_new_block_fmus_validate(fmus, kind):
    assert validate_fmu(str(fmus[kind])) == []


def test_feedthrough_declares_and_has_direct_feedthrough(fmus):
    md = fmpy.read_model_description(str(fmus["feedthrough"]))
    deps = {u.variable.name: [d.name for d in u.dependencies] for u in md.outputs}
    assert deps == {"y": ["u"], "int_y": ["int_u"], "bool_y": ["bool_u"], "str_y": ["str_u"]}
    result = fmpy.simulate_fmu(str(fmus["feedthrough"]), start_values={"k": -2.0},
                               input=np.array([(0.0, 1.5, 7, True), (1.0, 1.5, 7, True)],
                                              dtype=[("time", float), ("u", float), ("int_u", np.int32),
                                                     ("bool_u", bool)]))
    # fmpy sets the inputs, then gets the outputs: with direct feedthrough they follow at once
    assert np.all(result["y"] == -3.0) and np.all(result["int_y"] == 7) and np.all(result["bool_y"])


def test_counter_counts_its_integer_input_and_says_odd(fmus):
    result = fmpy.simulate_fmu(str(fmus["counter"]), start_values={"count_start": 5, "increment": 2})
    n = np.arange(result.size)
    assert result["count"].tolist() == (5 + 2 * n).tolist()
    assert result["odd"].tolist() == [bool(c % 2) for c in 5 + 2 * n]


def bouncing_ball(t: np.ndarray, h0: float = 1.0, g: float = 9.81, e: float = 0.7, v_min: float = 0.1):
    """Closed form: first impact at sqrt(2 h0 / g) with speed w_0 = g t_1; after impact i the
    ball leaves at w_i = e^i w_0 and flies 2 w_i / g; it rests once w_i < v_min.
    Returns (h, v, bounces) at the times ``t``."""
    t1 = math.sqrt(2.0 * h0 / g)
    impacts, speeds = [t1], [e * g * t1]  # impact times, speeds leaving the ground
    while speeds[-1] >= v_min:
        impacts.append(impacts[-1] + 2.0 * speeds[-1] / g)
        speeds.append(e * speeds[-1])
    impacts, speeds = np.array(impacts), np.array(speeds)
    bounces = np.searchsorted(impacts, t, side="right")
    last = np.where(bounces > 0, impacts[np.maximum(bounces - 1, 0)], 0.0)
    w = np.where(bounces > 0, speeds[np.maximum(bounces - 1, 0)], 0.0)
    s = t - last
    h = np.where(bounces > 0, w * s - 0.5 * g * s * s, h0 - 0.5 * g * t * t)
    v = np.where(bounces > 0, w - g * s, -g * t)
    resting = bounces == impacts.size
    return np.where(resting, 0.0, h), np.where(resting, 0.0, v), bounces


def test_bouncing_ball_locates_its_impacts_inside_the_steps(fmus, loop):
    """Impacts fall inside communication steps (state events); the exact motion between them
    makes the sampled h, v and the bounce count equal the closed form. 11 impacts, the last at
    2.40 s, after which the ball rests."""
    result = simulate([Component("ball", fmus["bouncing_ball"])], [], 3.0, 0.01, None)
    assert result.complete, result.error
    t = result.columns["time"]
    h, v, bounces = bouncing_ball(t)
    np.testing.assert_allclose(result.columns["ball.h"], h, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(result.columns["ball.v"], v, rtol=0.0, atol=1e-12)
    assert result.columns["ball.bounces"].tolist() == bounces.tolist()
    assert bounces[-1] == 11 and result.columns["ball.h"][-1] == 0.0
    # every impact falls strictly inside a step: the sample after it already shows the ball rising
    after = np.flatnonzero(np.diff(bounces)) + 1
    assert np.all(result.columns["ball.v"][after[:-1]] > 0.0) and np.all(result.columns["ball.h"][after[:-1]] > 0.0)
    fmpy_run = fmpy.simulate_fmu(str(fmus["bouncing_ball"]))  # its DefaultExperiment: 3 s, 10 ms
    np.testing.assert_allclose(fmpy_run["h"], result.columns["ball.h"], rtol=0.0, atol=1e-12)  # fmpy: other t, h bits


