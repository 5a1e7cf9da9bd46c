"""Systems whose FMUs are all native (C, no Python at run time), for the master's tests
(tests/cosim/test_steppers.py) and benchmark (benchmarks/bench_master.py):
SbwTorqueEstimatorNative.fmu and the plain C test blocks of tests/cfmu/blocks.c, with the units
the estimator's connectors need (cfmu_builder.with_units).

Each system function takes the FMUs of :func:`build` and a mapping component name -> extra
parameters, and returns ``(components, connections)`` for ``sim_harness.cosim.master.simulate``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from cfmu_builder import build_block_fmu, with_units

from sim_harness.cosim.master import Component, Connection

ESTIMATOR = "SbwTorqueEstimatorNative.fmu"


def build(folder: Path, estimator: Path | None = None) -> dict[str, Path]:
    """The FMUs, into ``folder``: the native estimator (``estimator`` if given, else built from
    fmu_src with its Python FMU's interface) and the blocks, by their role in the systems."""
    folder.mkdir(parents=True, exist_ok=True)
    if estimator is None:
        from fmu_src.builder.native_fmus import build_native_fmu
        from fmu_src.builder.python_fmus import FMU_SRC, build_fmu

        python_fmu = build_fmu(FMU_SRC / "models" / "sbw_torque_estimator.py", folder / "python")
        estimator = build_native_fmu(folder, python_fmu, platforms=("linux64",))
    kinds = {"speed": with_units("ramp", {"y": "m/s"}), "steer": with_units("ramp", {"y": "rad"}),
             "yaw": with_units("ramp", {"y": "rad/s"}), "accel": with_units("ramp", {"y": "m/s2"}),
             "hold": with_units("passthrough", {"u": "N.m", "y": "A"}), "ramp": "ramp", "gain": "gain",
             "counter": "counter", "feedthrough": "feedthrough", "terminate": "terminate"}
    return {"estimator": Path(estimator), **{name: build_block_fmu(kind, folder) for name, kind in kinds.items()}}


def estimators(fmus: Mapping[str, Path], parameters: Mapping[str, dict] | None = None):
    """Ramps give speed, steering angle, yaw rate and lateral acceleration; est1 steps on them,
    est2 on est1's effective steering angle; est2's fused torque comes back to est1 as its
    motor current through a pass-through listed last (a feedback loop against the order).
    ``parameters`` with a key ``lone`` adds a recorded ramp connected to nothing, with ``stair``
    the terminate block (an FMU that may end the simulation) before est2."""
    parameters = parameters or {}

    def comp(name, kind, base=None):
        return Component(name, fmus[kind], {**(base or {}), **parameters.get(name, {})})

    components = [comp("speed", "speed", {"slope": 1.0, "offset": 15.0}),
                  comp("steer", "steer", {"slope": 0.4, "offset": 0.01}),
                  comp("yaw", "yaw", {"slope": 0.1}), comp("accel", "accel", {"slope": 1.5}),
                  comp("est1", "estimator"), comp("est2", "estimator"), comp("hold", "hold")]
    if "lone" in parameters:
        components.append(comp("lone", "ramp", {"slope": 3.0}))
    if "stair" in parameters:
        components.insert(5, comp("stair", "terminate"))
    links = [Connection("speed", "y", "est1", "vehicle_speed"), Connection("speed", "y", "est2", "vehicle_speed"),
             Connection("steer", "y", "est1", "steer_angle"), Connection("yaw", "y", "est2", "yaw_rate"),
             Connection("accel", "y", "est2", "lateral_accel"), Connection("est1", "delta_e", "est2", "steer_angle"),
             Connection("est2", "torque_fusion", "hold", "u"), Connection("hold", "y", "est1", "motor_current")]
    return components, links


def typed(fmus: Mapping[str, Path], parameters: Mapping[str, dict] | None = None):
    """Integer and Boolean connections (4-byte values): a counter's count and parity into a
    feedthrough block, a ramp into its Real input."""
    parameters = parameters or {}
    components = [Component("count", fmus["counter"], {"count_start": 3}),
                  Component("ramp", fmus["ramp"], {"slope": -2.0, **parameters.get("ramp", {})}),
                  Component("ft", fmus["feedthrough"], {"k": 0.5})]
    links = [Connection("count", "count", "ft", "int_u"), Connection("count", "odd", "ft", "bool_u"),
             Connection("ramp", "y", "ft", "u")]
    return components, links


def chain(fmus: Mapping[str, Path], n_gains: int = 4):
    """A ramp through ``n_gains`` gains in a row: FMUs that do almost nothing, so that a run's
    cost is mostly the master's."""
    components = [Component("ramp", fmus["ramp"], {"slope": 1.0})]
    components += [Component(f"g{i}", fmus["gain"], {"k": 0.5}) for i in range(n_gains)]
    names = [c.name for c in components]
    return components, [Connection(a, "y", b, "u") for a, b in zip(names, names[1:], strict=False)]


#: the FMUs of systems/sbw_hil_native.ssd, every one native
NATIVE_FMUS = ("DriverNative", "SbwRackActuatorNative", "VehiclePlantNative", "SbwTorqueEstimatorNative")
SINE = {"maneuver": "sine", "sine_amplitude": 0.8, "sine_frequency": 1.5, "sine_start_time": 0.1}


def closed_loop(fmus_dir: Path, folder: Path):
    """The bench's closed loop (systems/sbw_hil_native.ssd: driver, rack, vehicle, estimator, every
    one native, their connections and seeds) with the FMUs taken from ``fmus_dir``, the driver on a
    1.5 Hz sine; None if one of the native FMUs is not there."""
    from session_systems import system_on

    from sim_harness.cosim.ssp import load_system

    native = {name: Path(fmus_dir) / f"{name}.fmu" for name in NATIVE_FMUS}
    if not all(path.is_file() for path in native.values()):
        return None
    with load_system(system_on("sbw_hil_native.ssd", native, folder)) as system:
        components = [Component(c.name, c.fmu, {**{k: v.value for k, v in c.parameters.items()},
                                                **(SINE if c.name == "driver" else {})})
                      for c in system.components]
        return components, list(system.connections)
