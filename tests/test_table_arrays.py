"""The estimator's tables as arrays of Real parameters (for hosts that write CSV or cannot set a
String), on both twins: the Python FMU and the native C FMU.

The reference is the String form: a table in the arrays must give the outputs of the same table
as a String bit for bit, and must be refused exactly where the String form's rules
(sbw_estimator.params.parse_keq_table, parse_grip_table) refuse the same numbers. The messages
are written out here as the interface promises them (the variable, the pair, the allowed form).
The value references of the variables that existed before are the stored list
tests/interface/estimator_variables.csv (both twins as built before the array form). Every FMU
call runs in a child process (tests/table_arrays_host.py), so a crash is a failed test.
"""

from __future__ import annotations

import csv
import json
import math
import random
import subprocess
import sys
from pathlib import Path

import fmpy
import pytest
from fmpy.validation import validate_fmu

from sbw_common.params import ParameterError
from sbw_estimator.params import EstimatorParameters, parse_grip_table, parse_keq_table

HERE = Path(__file__).parent
CHILD = HERE / "table_arrays_host.py"
TWINS = ("SbwTorqueEstimator", "SbwTorqueEstimatorNative")
STEPS = 600  # 0.6 s at 1 ms: the speed ramps past min_speed (2 m/s at 0.05 s)
GAIN = 4.0  # on the synthetic inputs (tests/table_arrays_host.py): |a_y| sweeps most of the keq table
KEQ = ("keq_table_points", "keq_table_lateral_accel", "keq_table_keq")
GRIP = ("grip_table_points", "grip_table_utilization", "grip_table_trail_ratio")
KEQ_RULE = ("pairs i = 1..keq_table_points of keq_table_lateral_accel_i : keq_table_keq_i with "
            "keq_table_lateral_accel_i >= 0 m/s2 strictly increasing and keq_table_keq_i > 0 N/rad, finite "
            "(at least one pair, at most 32)")
GRIP_RULE = ("pairs i = 1..grip_table_points of grip_table_utilization_i : grip_table_trail_ratio_i with "
             "grip_table_utilization_i in [0, 1] strictly increasing and grip_table_trail_ratio_i in [0, 2] "
             "strictly decreasing, finite (at least two pairs, at most 32)")


def twins_run(plant_fmus, cases: list[dict]) -> dict[str, list[dict]]:
    """Each twin's results of ``cases`` (tests/table_arrays_host.py), one child process each."""
    out = {}
    for name in TWINS:
        done = subprocess.run([sys.executable, str(CHILD), str(plant_fmus[name])], input=json.dumps(cases),
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, f"{name}: the host died (exit {done.returncode}): {done.stderr[-3000:]}"
        out[name] = json.loads(done.stdout.strip().splitlines()[-1])
    return out


def arrays(names: tuple[str, str, str], xs, ys, **more) -> dict:
    """The parameters that put the pairs (xs, ys) into the arrays ``names``."""
    points, x, y = names
    values = {points: len(xs)}
    for i, (a, b) in enumerate(zip(xs, ys, strict=True), start=1):
        values[f"{x}_{i}"] = a
        values[f"{y}_{i}"] = b
    values.update(more)
    return values


def as_string(xs, ys) -> str:
    return ", ".join(f"{x!r}:{y!r}" for x, y in zip(xs, ys, strict=True))


def installed():
    """The installed calibration's tables, parsed from their Strings: (keq xs, ys), (grip xs, ys)."""
    p = EstimatorParameters()
    return parse_keq_table(p.keq_table), parse_grip_table(p.grip_table)


def test_the_installed_tables_in_arrays_give_the_outputs_of_their_strings_bit_for_bit(plant_fmus) -> None:
    (kx, ky), (gx, gy) = installed()
    other_keq = "0:90000, 3:80000"  # a valid table of other numbers: in the String only, it changes the outputs
    # a grip table that reads >= 0.7 near the trail ratio 1 of this run, where the grip output takes
    # the table's value (the installed one reads ~0.16 there, and only picks the branch)
    informative = "0.7513:1.4999, 0.9517:0.5003"
    ix, iy = parse_grip_table(informative)
    cases = [
        {"steps": STEPS, "gain": GAIN},  # the Strings (the defaults): the reference
        {"steps": STEPS, "gain": GAIN, "set": {**arrays(KEQ, kx, ky), **arrays(GRIP, gx, gy)}},
        # with the arrays in use the Strings are not read: other tables there change nothing
        {"steps": STEPS, "gain": GAIN, "set": {**arrays(KEQ, kx, ky), **arrays(GRIP, gx, gy), "keq_table": other_keq,
                                 "grip_table": informative}},
        {"steps": STEPS, "gain": GAIN, "set": {"grip_table": informative}},
        {"steps": STEPS, "gain": GAIN, "set": {**arrays(KEQ, kx, ky), **arrays(GRIP, ix, iy)}},
        {"steps": STEPS, "gain": GAIN, "set": {"keq_table": other_keq}},  # the checks' check: the keq table matters
    ]
    got = twins_run(plant_fmus, cases)
    python, native = got[TWINS[0]], got[TWINS[1]]
    assert python == native  # the twins: the same outcomes, messages and bits
    ref = python[0]
    assert ref["outcome"] == "ok" and len(ref["rows"]) == STEPS
    assert python[1] == ref and python[2] == ref
    assert python[3]["outcome"] == "ok" and python[4] == python[3]  # the informative grip table, both forms
    assert python[3]["rows"] != ref["rows"] and python[5]["rows"] != ref["rows"]  # both tables matter
    outputs = [v.name for v in fmpy.read_model_description(str(plant_fmus[TWINS[0]])).modelVariables
               if v.causality == "output"]
    keq, grip = outputs.index("keq"), outputs.index("front_grip_utilization")
    assert len({row[keq] for row in ref["rows"]}) > 10  # the run reads the keq table at many points
    assert len({row[grip] for row in python[3]["rows"]}) > 10  # and the grip table


def test_pairs_beyond_the_points_are_ignored(plant_fmus) -> None:
    (kx, ky), (gx, gy) = installed()
    filled = {"keq_table": "not a table", "grip_table": "1:1"}  # not read either: the arrays hold both
    for names, n in ((KEQ, len(kx)), (GRIP, len(gx))):
        for i in range(n + 1, 33):  # what the rule would refuse, and NaN
            filled[f"{names[1]}_{i}"] = "nan" if i % 2 else -1.0
            filled[f"{names[2]}_{i}"] = -5.0 if i % 2 else "inf"
    first = {**arrays(KEQ, kx, ky), **arrays(GRIP, gx, gy)}
    cases = [{"steps": STEPS, "gain": GAIN}, {"steps": STEPS, "gain": GAIN, "set": {**first, **filled}}]
    got = twins_run(plant_fmus, cases)
    assert got[TWINS[0]] == got[TWINS[1]]
    assert got[TWINS[0]][1] == got[TWINS[0]][0] and got[TWINS[0]][0]["outcome"] == "ok"


def keq_refusal(name: str, value: str, pair: int, n: int) -> str:
    return f"parameter '{name}' = {value} (pair {pair} of keq_table_points = {n}) is invalid: allowed {KEQ_RULE}"


def grip_refusal(name: str, value: str, pair: int, n: int) -> str:
    return f"parameter '{name}' = {value} (pair {pair} of grip_table_points = {n}) is invalid: allowed {GRIP_RULE}"


#: (keq or grip, xs, ys, the message), each refused by the String form's rules as well (when it
#: has pairs); the first offending variable is named, x before y in a pair
BAD = {
    "grip one pair": ("grip", [0.5], [1.0],
                      "parameter 'grip_table_points' = 1 is invalid: allowed 0 (the String grip_table holds the "
                      f"table) or 2 to 32 {GRIP_RULE}"),
    "keq not increasing": ("keq", [0.0, 2.0, 2.0], [5e4, 4e4, 3e4],
                           keq_refusal("keq_table_lateral_accel_3", "2.0", 3, 3)),
    "keq decreasing": ("keq", [1.0, 0.5], [5e4, 4e4], keq_refusal("keq_table_lateral_accel_2", "0.5", 2, 2)),
    "keq negative a_y": ("keq", [-0.1, 1.0], [5e4, 4e4], keq_refusal("keq_table_lateral_accel_1", "-0.1", 1, 2)),
    "keq zero stiffness": ("keq", [0.0, 1.0], [5e4, 0.0], keq_refusal("keq_table_keq_2", "0.0", 2, 2)),
    "keq nan": ("keq", [0.0, 1.0], [math.nan, 4e4], keq_refusal("keq_table_keq_1", "nan", 1, 2)),
    "keq inf a_y": ("keq", [0.0, math.inf], [5e4, 4e4], keq_refusal("keq_table_lateral_accel_2", "inf", 2, 2)),
    "keq both bad: x named": ("keq", [0.0, -1.0], [5e4, -4e4],
                              keq_refusal("keq_table_lateral_accel_2", "-1.0", 2, 2)),
    "grip utilisation above 1": ("grip", [0.2, 1.5], [1.0, 0.5], grip_refusal("grip_table_utilization_2", "1.5", 2, 2)),
    "grip ratio above 2": ("grip", [0.2, 0.5], [2.5, 0.5], grip_refusal("grip_table_trail_ratio_1", "2.5", 1, 2)),
    "grip ratio not decreasing": ("grip", [0.2, 0.5, 0.9], [1.0, 0.8, 0.8],
                                  grip_refusal("grip_table_trail_ratio_3", "0.8", 3, 3)),
    "grip utilisation not increasing": ("grip", [0.2, 0.2], [1.0, 0.5],
                                        grip_refusal("grip_table_utilization_2", "0.2", 2, 2)),
    "grip nan": ("grip", [0.2, math.nan], [1.0, 0.5], grip_refusal("grip_table_utilization_2", "nan", 2, 2)),
    "grip tiny": ("grip", [0.0, 5e-324], [1e-300, 0.0], None),  # valid: denormals and the ends of the ranges
}


def _set(names, xs, ys) -> dict:
    return {k: ("nan" if isinstance(v, float) and math.isnan(v) else "inf" if v == math.inf else v)
            for k, v in arrays(names, xs, ys).items()}


def test_bad_arrays_are_refused_identically_by_both_twins_naming_the_variable(plant_fmus) -> None:
    cases = []
    for table, xs, ys, _ in BAD.values():
        cases.append({"set": _set(KEQ if table == "keq" else GRIP, xs, ys)})
        parse = parse_keq_table if table == "keq" else parse_grip_table
        expect_ok = _ is None
        try:  # the reference: the String form of the same numbers
            parse(as_string(xs, ys))
            string_ok = True
        except ParameterError:
            string_ok = False
        assert string_ok == expect_ok, (xs, ys)
    for points, value in (("keq_table_points", 33), ("grip_table_points", 33), ("keq_table_points", -1)):
        cases.append({"set": {points: value}})
    got = twins_run(plant_fmus, cases)
    assert got[TWINS[0]] == got[TWINS[1]]
    messages = [m for _, _, _, m in BAD.values()] + [
        "parameter 'keq_table_points' = 33 is invalid: allowed [0, 32]",
        "parameter 'grip_table_points' = 33 is invalid: allowed [0, 32]",
        "parameter 'keq_table_points' = -1 is invalid: allowed [0, 32]"]
    for case, result, message in zip(cases, got[TWINS[0]], messages, strict=True):
        if message is None:
            assert result["outcome"] == "ok" and result["errors"] == [], case
            continue
        assert result["outcome"] == "refused", case
        assert len(result["errors"]) == 1, result["errors"]
        assert result["errors"][0].endswith(f"initialization failed: ParameterError: {message}"), result["errors"][0]


def test_the_arrays_accept_exactly_the_tables_the_string_form_accepts(plant_fmus) -> None:
    """Seeded tables near the rules' edges: each twin accepts one exactly if the String parser
    accepts its String, and refuses it naming one of its variables."""
    rng = random.Random(2016)
    cases, expected = [], []
    for k in range(32):
        table = "keq" if k % 2 == 0 else "grip"
        pick = rng.sample if rng.random() < 0.7 else rng.choices  # distinct values, or maybe repeated
        if table == "keq":
            n = rng.randint(1, 5)
            xs = sorted(pick([0.0, 0.5, 1.0, 2.0, 3.0, 8.5], k=n))
            ys = rng.choices([1e5, 5e4, 1.0, 5e-324, 0.0, -1.0], weights=[4, 4, 2, 1, 1, 1], k=n)
        else:
            n = rng.choice([1, 2, 2, 3, 3, 4])
            xs = sorted(pick([0.0, 0.2, 0.5, 0.9, 1.0, 1.01], k=n))
            ys = sorted(pick([2.01, 2.0, 1.5, 1.0, 0.5, 0.0], k=n), reverse=True)
        try:
            (parse_keq_table if table == "keq" else parse_grip_table)(as_string(xs, ys))
            expected.append(True)
        except ParameterError:
            expected.append(False)
        cases.append({"set": arrays(KEQ if table == "keq" else GRIP, xs, ys)})
    assert 8 <= sum(expected) <= 24  # both kinds are well represented
    got = twins_run(plant_fmus, cases)
    assert got[TWINS[0]] == got[TWINS[1]]
    for case, result, ok in zip(cases, got[TWINS[0]], expected, strict=True):
        assert (result["outcome"] == "ok") == ok, (case, result["errors"])
        if not ok:
            named = result["errors"][0].split("ParameterError: parameter '")[1].split("'")[0]
            assert named in case["set"], named


def test_a_state_restores_the_arrays_and_rebuilds_the_tables_from_them(plant_fmus) -> None:
    (kx, ky), (gx, gy) = installed()
    scaled = [0.8 * k for k in ky]  # another keq table: a fresh instance (the String's) would differ
    shifted = [min(2.0, r + 0.01) for r in gy]
    set_ = {**arrays(KEQ, kx, scaled), **arrays(GRIP, gx, shifted), "keq_table_lateral_accel_32": 7.5}
    cases = [{"steps": STEPS, "gain": GAIN, "set": set_},
             {"steps": STEPS, "gain": GAIN, "set": set_, "state_at": STEPS // 2},
             {"steps": STEPS, "gain": GAIN}]
    got = twins_run(plant_fmus, cases)
    assert got[TWINS[0]] == got[TWINS[1]]
    straight, restored, default = got[TWINS[0]]
    assert straight["outcome"] == "ok" and restored["errors"] == []
    assert restored["rows"] == straight["rows"]
    assert straight["rows"] != default["rows"]
    read = restored["read"]
    for name, value in set_.items():
        assert read[name] == (value if isinstance(value, int) else float(value).hex()), name


def test_the_variables_that_existed_keep_their_value_references(plant_fmus) -> None:
    with open(HERE / "interface" / "estimator_variables.csv", newline="") as fh:
        before = [(r["name"], int(r["value_reference"]), r["type"], r["causality"]) for r in csv.DictReader(fh)]
    new = ["keq_table_points", "grip_table_points"] + [
        f"{base}_{i}" for base in ("keq_table_lateral_accel", "keq_table_keq", "grip_table_utilization",
                                   "grip_table_trail_ratio") for i in range(1, 33)]
    # the fusion's parameters added since, after the arrays
    new += ["dr_linear_consistency_ratio", "gain_limit_process_noise"]
    for name in TWINS:
        md = fmpy.read_model_description(str(plant_fmus[name]))
        now = [(v.name, v.valueReference, v.type, v.causality) for v in md.modelVariables]
        assert now[:len(before)] == before, name
        assert [n for n, *_ in now[len(before):]] == new, name
        types = {n: (t, c, v.variability, v.start) for (n, _, t, c), v in zip(now, md.modelVariables, strict=True)}
        assert types["keq_table_points"] == ("Integer", "parameter", "fixed", "0")
        assert types["grip_table_trail_ratio_32"] == ("Real", "parameter", "fixed", "0.0")
        units = {v.name: v.unit for v in md.modelVariables}
        assert (units["keq_table_lateral_accel_1"], units["keq_table_keq_1"]) == ("m/s2", "N/rad")


@pytest.mark.parametrize("name", TWINS)
def test_fmpy_validates_both_fmus(plant_fmus, name) -> None:
    assert validate_fmu(str(plant_fmus[name])) == []
