"""The estimator's FMI cross-check files, written next to ``SbwTorqueEstimatorNative.fmu``.

``cross-check/SbwTorqueEstimatorNative/``: ``_in.csv``, a seeded synthetic excitation over the
default experiment (2 s at 1 ms); ``_ref.csv``, the Python package's outputs on it; ``_ref.opt``.
The estimator's spec (:data:`fmu_src.native.specs.ESTIMATOR`) names
:func:`estimator_cross_check_files` as its extra files.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from xml.etree import ElementTree

ESTIMATOR_INPUTS = ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "motor_current", "rack_position")


def cross_check_inputs(times: Sequence[float]) -> list[tuple[float, ...]]:
    """The cross-check's inputs at ``times``: a synthetic, seeded excitation of every branch.

    The speed ramps from 0 to 20 m/s over 0.5 s (the model-based parts start at ``min_speed``),
    the road-wheel angle is a 1 Hz sine of 0.03 rad, yaw rate and lateral acceleration follow
    the steady-state linear bicycle (wheelbase 2.58 m, understeer 0.0025 s2/m), the rack moves
    with the steering arm and the motor current is a phase-shifted sine; yaw rate, lateral
    acceleration and current carry white noise (numpy seed 2016).
    """
    import numpy as np

    rng = np.random.default_rng(2016)
    rows = []
    for t in times:
        speed = min(20.0, 40.0 * t)
        steer = 0.03 * math.sin(2.0 * math.pi * t)
        yaw = speed * steer / 2.58 / (1.0 + 0.0025 * speed * speed) + 0.002 * rng.standard_normal()
        accel = speed * yaw + 0.06 * rng.standard_normal()
        current = 12.0 * math.sin(2.0 * math.pi * t + 0.2) + 0.3 * rng.standard_normal()
        rows.append((steer, speed, yaw, accel, current, 0.135 * steer))
    return [tuple(float(v) for v in r) for r in rows]


def estimator_cross_check_files(model_description: bytes) -> dict[str, str]:
    """``_in.csv``, ``_ref.csv`` and ``_ref.opt`` of the FMI cross-check for the default
    experiment, in ``cross-check/SbwTorqueEstimatorNative/``: :func:`cross_check_inputs` and the
    Python package's outputs on them (the outputs at ``t`` are those of the step that ends at
    ``t``)."""
    from sbw_estimator.estimator import FusionEstimator

    root = ElementTree.fromstring(model_description)
    identifier = root.find("CoSimulation").get("modelIdentifier")
    experiment = root.find("DefaultExperiment")
    start = float(experiment.get("startTime", 0.0))
    stop, step = float(experiment.get("stopTime")), float(experiment.get("stepSize"))
    outputs = [(sv.get("name"), next(iter(sv)).tag) for sv in root.iter("ScalarVariable")
               if sv.get("causality") == "output"]
    times = [start + k * step for k in range(round((stop - start) / step) + 1)]
    values = cross_check_inputs(times)
    est = FusionEstimator()
    inputs, refs = io.StringIO(), io.StringIO()
    win, wref = csv.writer(inputs, lineterminator="\n"), csv.writer(refs, lineterminator="\n")
    win.writerow(["time", *ESTIMATOR_INPUTS])
    wref.writerow(["time", *(n for n, _ in outputs)])
    for k, t in enumerate(times):
        win.writerow([repr(t), *map(repr, values[k])])
        out = est.out if k == 0 else est.step(step, *values[k - 1])  # k = 0: after initialization
        wref.writerow([repr(t), *(repr(float(getattr(out, name))) if kind == "Real" else str(int(getattr(out, name)))
                                  for name, kind in outputs)])
    opt = f"StartTime, {start!r}\nStopTime, {stop!r}\nStepSize, {step!r}\nRelTol, 1e-06\n"
    folder = f"cross-check/{identifier}"
    return {f"{folder}/{identifier}_in.csv": inputs.getvalue(), f"{folder}/{identifier}_ref.csv": refs.getvalue(),
            f"{folder}/{identifier}_ref.opt": opt}
