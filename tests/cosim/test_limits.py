"""Limits checked before any work (sim_harness.cosim.limits): the size of a run (rows x columns x
8 bytes, the step count) and parameter values against the ranges the FMUs declare."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest
from fmpy.model_description import Item, ScalarVariable, SimpleType

from sim_harness.cosim import limits
from sim_harness.cosim.errors import InputError
from sim_harness.cosim.limits import Limits, RunTooLargeError, allowing, check_range, declared_ranges, estimate
from sim_harness.cosim.master import Component, SystemDefinitionError, simulate


def test_the_estimate_is_rows_times_columns_times_8_bytes() -> None:
    est = estimate(0.0, 8.0, 1e-12, None, 11)
    assert est.steps == pytest.approx(8e12) and est.rows == pytest.approx(8e12 + 1)
    assert est.nbytes == pytest.approx((8e12 + 1) * 11 * 8)
    assert estimate(0.0, 1.0, 0.001, 0.01, 3).rows == 101  # one row per output interval, and t = 0
    assert math.isinf(estimate(0.0, 1e308, 1e-12, None, 2).steps)  # overflow is a size too, not a crash
    assert estimate(0.0, "ten", 0.001, None, 2) is None  # the grid's own check reports that
    assert limits.size_text(1e12 * 8) == "7.28 TiB"


def test_a_run_over_the_limits_is_refused_with_its_values_and_how_to_raise_them() -> None:
    with pytest.raises(RunTooLargeError) as info:
        limits.check_record(0.0, 1e9, 0.001, None, 5, where="sys.ssd")
    assert str(info.value) == ("sys.ssd: stop_time = 1000000000.0 s, step_size = 0.001 s: 1e+12 steps, over the "
                               "limit of 100000000 steps; raise the limit with --max-steps N (Python: "
                               "sim_harness.cosim.limits.allowing)")
    assert isinstance(info.value, InputError)  # exit 2
    with pytest.raises(RunTooLargeError, match=r"a record of 1000001 rows x 5 columns x 8 bytes = 38.1 MiB, "
                                               r"over the limit of 1 MiB; record fewer signals .* --max-record-mb MB"):
        with allowing(Limits(max_record_mb=1)):
            limits.check_record(0.0, 1000.0, 0.001, None, 5)
    limits.check_record(0.0, 1000.0, 0.001, None, 5)  # the defaults again outside the block
    with allowing(Limits(max_steps=2e12)):
        limits.check_record(0.0, 1e9, 0.001, 1000.0, 5)


@pytest.mark.parametrize("kwargs", [{"max_record_mb": 0}, {"max_steps": -1}, {"max_steps": math.inf}])
def test_limits_are_positive_numbers(kwargs) -> None:
    with pytest.raises(InputError, match=r"--max-(record-mb|steps) .*: allowed a number > 0"):
        Limits(**kwargs)


def test_simulate_refuses_before_instantiating(fmu_path, monkeypatch) -> None:
    """The master's one call, before its grid is resolved: nothing instantiated."""
    import sim_harness.cosim.instances as instances

    monkeypatch.setattr(instances.Instance, "__init__", lambda *a, **k: pytest.fail("an FMU was instantiated"))
    comp = [Component("m", fmu_path)]
    with pytest.raises(RunTooLargeError, match=r"step_size = 1e-12 s: 1e\+12 steps"):
        simulate(comp, [], 1.0, 1e-12)
    with pytest.raises(RunTooLargeError, match=r"inf steps"):
        simulate(comp, [], 1e308, 1e-12)  # (the grid's float overflow never reached)


def real(name="p", type="Real", **kw) -> ScalarVariable:
    v = ScalarVariable(name=name, valueReference=1, type=type, causality="parameter", variability="fixed", **kw)
    return v


def test_fmi_min_max_and_enumeration_items_are_the_ranges() -> None:
    check_range(real(min="0.5", max="2"), 2.0)
    with pytest.raises(ValueError, match=r"2\.5 is outside the range the FMU declares for it: allowed \[0\.5, 2\] "
                                         r"\(min/max in the modelDescription\)"):
        check_range(real(min="0.5", max="2"), 2.5)
    with pytest.raises(ValueError, match=r"allowed \[-inf, 2\]"):
        check_range(real(max="2"), math.inf)
    typed = real(declaredType=SimpleType(name="Positive", type="Real", min="0"))
    with pytest.raises(ValueError, match=r"-1\.0 is outside .* \[0, inf\]"):
        check_range(typed, -1.0)  # the declared type's min
    enum = ScalarVariable(name="mode", valueReference=2, type="Enumeration", causality="parameter",
                          declaredType=SimpleType(name="Mode", type="Enumeration",
                                                  items=[Item("a", "1"), Item("b", "2")]))
    check_range(enum, 2)
    with pytest.raises(ValueError, match=r"3 is outside .* one of 1, 2 \(the items of Mode\)"):
        check_range(enum, 3)
    assert check_range(real(), 1e300) == 1e300  # nothing declared, nothing checked


@pytest.mark.parametrize(("description", "good", "bad", "allowed"), [
    ("road friction (allowed (0.0, 1.5])", 1.5, 0.0, "(0.0, 1.5]"),
    ("mass (allowed (0.0, 100000.0] kg)", 1.0, math.inf, "(0.0, 100000.0] kg"),
    ("gain (allowed [0.0, 100000000000.0] N/(m.s))", 0.0, -1e-9, "[0.0, 100000000000.0] N/(m.s)"),
    ("offset (allowed (-inf, inf))", -1e300, math.nan, "(-inf, inf)"),
    ("class (allowed one of 0, 1, 2, 3, 4, 5)", 5, 6, "one of 0, 1, 2, 3, 4, 5"),
    ("manoeuvre (allowed one of 'dlc', 'sine')", "sine", "zigzag", "one of 'dlc', 'sine'"),
    ("a switch (allowed one of True, False)", False, None, None),
    ("a path (allowed a string of at most 8 bytes)", "a/b.csv", "a/b/c.csv", "a string of at most 8 bytes"),
    ("a path (allowed a string of at most 8 bytes)", "\u00e9\u00e9\u00e9\u00e9", "\u00e9\u00e9\u00e9\u00e9x",
     "a string of at most 8 bytes"),  # bytes of UTF-8, not characters
    ("a table (allowed 'x:y, ...' increasing (at most 9 pairs and 12 bytes; ASCII))", "1:2, 3:4", "1:2, 3:4, 5:6",
     "a string of at most 12 bytes"),
])  # fmt: skip
def test_the_allowed_range_this_projects_fmus_publish_in_descriptions(description, good, bad, allowed) -> None:
    v = real(description=description, type="String" if isinstance(good, str) else "Real")
    assert check_range(v, good) == good
    if bad is not None:
        with pytest.raises(ValueError) as info:
            check_range(v, bad)
        assert str(info.value) == f"{bad!r} is outside the range the FMU declares for it: allowed {allowed}"


@pytest.mark.parametrize("description", ["(allowed anything)", "allowed (0, 1]", "(allowed (0, 1] kg) and more",
                                         "(allowed one of os.system('x'))", "(allowed [a, b])"])
def test_other_descriptions_declare_nothing(description) -> None:
    assert declared_ranges(real(description=description)) == []


def test_every_parameter_of_this_projects_fmus_has_its_published_range(plant_fmus) -> None:
    from sim_harness.cosim.fmus import read_fmu_description
    from sim_harness.cosim.system import coerce

    for fmu in plant_fmus.values():
        md, _ = read_fmu_description(fmu)
        for v in md.modelVariables:
            if v.causality == "parameter" and "(allowed " in (v.description or ""):
                assert declared_ranges(v), (md.modelName, v.name, v.description)
                start = {"Real": float, "Integer": int, "Boolean": lambda s: s in ("true", "1"),
                         "String": str}[v.type](v.start)
                check_range(v, coerce(v, start))  # the defaults are inside


def with_min_max(fmu: Path, dest: Path, variable: str, lo: str, hi: str) -> Path:
    """A copy of ``fmu`` whose modelDescription gives ``variable`` FMI min/max attributes."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as out:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "modelDescription.xml":
                root = ET.fromstring(data)
                sv = next(e for e in root.iter("ScalarVariable") if e.get("name") == variable)
                sv[0].set("min", lo)
                sv[0].set("max", hi)
                data = ET.tostring(root, xml_declaration=True, encoding="UTF-8")
            out.writestr(info, data)
    return dest


def test_a_parameter_outside_fmi_min_max_is_refused_before_instantiation(tmp_path, monkeypatch) -> None:
    from cfmu_builder import CFmuBuildError, build_block_fmu

    try:
        fmu = build_block_fmu("first_order", tmp_path)
    except CFmuBuildError as exc:
        pytest.skip(str(exc))
    bounded = with_min_max(fmu, tmp_path / "bounded.fmu", "tau", "0.01", "10")
    assert simulate([Component("lag", bounded, {"tau": 10.0})], [], 0.01, 0.001).complete
    import sim_harness.cosim.instances as instances

    monkeypatch.setattr(instances.Instance, "__init__", lambda *a, **k: pytest.fail("an FMU was instantiated"))
    with pytest.raises(SystemDefinitionError) as info:
        simulate([Component("lag", bounded, {"tau": 99.0, "k": 2.0})], [], 0.01, 0.001, where="lag.ssd")
    assert info.value.problems == ["lag.ssd: parameter lag.tau (Real): 99.0 is outside the range the FMU declares "
                                   "for it: allowed [0.01, 10] (min/max in the modelDescription)"]
