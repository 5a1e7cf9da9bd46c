"""The table of a native FMU's variables, generated: ``sbw_variables.h`` and ``sbw_variables.c``.

:func:`variable_table` makes both from the Python twin's modelDescription, from the twin's
starting values of its outputs and from the parameter dataclasses of the FMU's spec
(:class:`~fmu_src.native.specs.NativeFmu`): each parameter's allowed range and choices, worded as
the twin words them, and the order the twin checks them in, so the defaults and the ranges
cannot drift apart. A variable the C struct lacks, or has with another type, fails the
compilation; a family of variables ``<base>_1`` .. ``<base>_N`` named in the spec's ``arrays``
is the C array member ``<base>[N]`` (``<base>_i`` at ``<base>[i - 1]``), and an array of another
length fails it too.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping
from typing import Any
from xml.etree import ElementTree

from fmu_src.native.specs import NativeBuildError, NativeFmu

#: the files :func:`variable_table` writes
GENERATED = ("sbw_variables.c", "sbw_variables.h")


def _c_string(text: str) -> str:
    out = []
    for ch in text:
        code = ord(ch)
        if ch in '"\\':
            out.append("\\" + ch)
        elif 32 <= code < 127:
            out.append(ch)
        else:
            out.extend(f"\\{b:03o}" for b in ch.encode("utf-8"))
    return '"' + "".join(out) + '"'


def _c_double(value: float) -> str:
    if math.isinf(value):
        return "HUGE_VAL" if value > 0 else "-HUGE_VAL"
    return repr(float(value))


def _load(dotted: str) -> Any:
    module, _, name = dotted.partition(":")
    return getattr(importlib.import_module(module), name)


def _parameter_fields(spec: NativeFmu) -> dict[str, tuple[int, Mapping[str, Any]]]:
    """Variable name -> (group, metadata) of every parameter of the spec's dataclasses, with the
    FMUs' own lower bounds (fmu_src.runtime.variables.FMU_LOWER_BOUNDS), as the twin checks them."""
    from fmu_src.runtime.variables import fmu_metadata

    out = {}
    for group, (cls, prefix) in enumerate(spec.parameter_sets):
        for field, meta in fmu_metadata(_load(cls)):
            out[prefix + field.name] = (group, meta)
    return out


def _output_starts(spec: NativeFmu) -> dict[str, Any]:
    """The twin's values of its outputs before initialization (what its getters return then)."""
    slave = _load(spec.twin_class)(instance_name="native_fmu")
    if slave._sbw_define_error is not None:
        raise NativeBuildError(f"{spec.twin_class}: {slave._sbw_define_error}")
    return {name: getattr(slave, name) for name, info in slave._sbw_info.items() if info.causality == "output"}


def _member_name(spec: NativeFmu, name: str, families: dict[str, dict[int, str]] | None = None,
                 causality: str = "") -> str:
    """The member of a variable in the model's data, past its place: ``name``, or ``base[i - 1]``
    for ``base_i`` of a family of :attr:`NativeFmu.arrays` (recorded in ``families``)."""
    base, _, index = name.rpartition("_")
    if base in spec.arrays and index.isdigit() and not index.startswith("0"):
        if families is not None:
            families[base][int(index)] = causality
        return f"{base}[{int(index) - 1}]"
    return name


_KINDS = {"Real": "SBW_REAL", "Integer": "SBW_INTEGER", "Boolean": "SBW_BOOLEAN", "String": "SBW_STRING"}
_C_TYPES = {"Real": "double *", "Integer": "int *", "Boolean": "int *"}


def variable_table(spec: NativeFmu, model_description: bytes, guid: str) -> tuple[str, str]:
    """The generated ``sbw_variables.h`` and ``sbw_variables.c`` for a twin's modelDescription."""
    from sbw_common.params import allowed_range

    fields = _parameter_fields(spec)
    output_starts = _output_starts(spec)
    root = ElementTree.fromstring(model_description)
    rows, real_outputs, checks = [], [], []
    families: dict[str, dict[int, str]] = {base: {} for base in spec.arrays}  # base -> index -> causality
    for index, sv in enumerate(root.iter("ScalarVariable")):
        name, vr, causality = sv.get("name"), int(sv.get("valueReference")), sv.get("causality")
        if vr != index:
            raise NativeBuildError(f"value references must be 0..n-1 in order: {name} has {vr}, not {index}")
        typed = next(iter(sv))
        kind = _KINDS.get(typed.tag)
        if kind is None:
            raise NativeBuildError(f"variable {name}: type {typed.tag} is not supported by the native FMU")
        if causality not in spec.places:
            raise NativeBuildError(f"variable {name}: causality {causality} is not supported")
        member = spec.places[causality] + _member_name(spec, name, families, causality)
        start: Any = output_starts[name] if causality == "output" else typed.get("start")
        start_string, start_value = "", 0.0
        if typed.tag == "String":
            start_string = str(start)
        elif typed.tag == "Boolean":
            start_value = 1.0 if start in (True, "true", "1") else 0.0
        else:
            start_value = float(start)
        low = high = 0.0
        has_low = has_high = low_open = high_open = 0
        allowed, choices, group = "", "NULL", -1
        n_choices = 0
        if causality == "parameter" and name in fields:
            group, meta = fields[name]
            if not spec.layer_checks:
                group = -1
            allowed = allowed_range(meta)
            if meta.get("choices") is not None and typed.tag in ("String", "Integer"):
                values = [str(c) for c in meta["choices"]]
                choices, n_choices = f"CHOICES_{vr}", len(values)
                checks.append(f"static const char *const CHOICES_{vr}[] = {{"
                              + ", ".join(map(_c_string, values)) + "};")
            elif meta.get("choices") is not None and typed.tag != "Boolean":
                raise NativeBuildError(f"parameter {name}: choices of a {typed.tag} are not supported")
            elif typed.tag in ("Real", "Integer"):
                if meta["low"] is not None:
                    has_low, low, low_open = 1, float(meta["low"]), int(bool(meta["low_open"]))
                if meta["high"] is not None:
                    has_high, high, high_open = 1, float(meta["high"]), int(bool(meta["high_open"]))
        if causality == "output" and typed.tag == "Real":
            real_outputs.append(vr)
        role = {"input": "SBW_INPUT", "output": "SBW_OUTPUT", "parameter": "SBW_PARAMETER"}[causality]
        rows.append((member, typed.tag,
                     f"    {{{_c_string(name)}, {kind}, {role}, offsetof({spec.data_type}, {member}), "
                     f"sizeof(MEMBER({member})), {_c_double(start_value)}, {_c_string(start_string)}, "
                     f"{has_low}, {low_open}, {has_high}, {high_open}, {_c_double(low)}, {_c_double(high)}, "
                     f"{choices}, {n_choices}, {_c_string(allowed)}, {group}}},"))
    if not real_outputs:
        real_outputs.append(-1)  # (C99 has no empty arrays; SBW_N_REAL_OUTPUTS is 0 then)
        n_real = 0
    else:
        n_real = len(real_outputs)
    # every member has its variable's type: a mismatch is an incompatible assignment (unevaluated)
    type_checks = [f"sizeof(*({_C_TYPES[tag]}*)0 = &MEMBER({member}))" if tag != "String"
                   else f"sizeof(*(char **)0 = MEMBER({member}))" for member, tag, _ in rows]
    # and every family's C array has as many elements as the family has variables
    array_checks = []
    for base, members in families.items():
        count = len(members)
        if count == 0 or sorted(members) != list(range(1, count + 1)) or len(set(members.values())) != 1:
            raise NativeBuildError(f"the variables {base}_i must be {base}_1 .. {base}_N of one causality: "
                                   f"found {sorted(members)}")
        array = spec.places[next(iter(members.values()))] + base
        array_checks.append(f"sizeof(MEMBER({array})) == {count} * sizeof(MEMBER({array})[0])")
    banner = (f"/* Generated by fmu_src/native/variable_table.py from {spec.twin}.fmu's modelDescription and\n"
              " * its parameter dataclasses: do not edit. */\n")
    header = (banner + "#ifndef SBW_VARIABLES_H\n#define SBW_VARIABLES_H\n\n#include \"sbw_fmu.h\"\n\n"
              f"#define SBW_MODEL_IDENTIFIER {_c_string(spec.identifier)}\n"
              f"#define SBW_GUID {_c_string(guid)}\n"
              f"#define SBW_N_VARIABLES {len(rows)}\n"
              f"#define SBW_N_GROUPS {len(spec.parameter_sets) if spec.layer_checks else 0}\n"
              f"#define SBW_MAX_STEP_SIZE {_c_double(spec.max_step_size)} /* s */\n"
              f"#define SBW_N_REAL_OUTPUTS {n_real}\n\n"
              "/* every variable, indexed by its value reference */\n"
              "extern const sbw_variable SBW_VARIABLES[SBW_N_VARIABLES];\n"
              "/* the value references of the Real outputs (checked finite after every step) */\n"
              f"extern const unsigned SBW_REAL_OUTPUTS[{max(n_real, 1)}];\n\n#endif\n")
    model_headers = "".join(f'#include "{h}"\n' for h in spec.headers)
    source = (banner + "#include <math.h>\n#include <stddef.h>\n\n" + model_headers
              + "#include \"sbw_variables.h\"\n\n"
              f"#define MEMBER(m) ((({spec.data_type} *)0)->m)\n\n"
              "/* each member of the data has its variable's FMI type (else the compiler complains here) */\n"
              "typedef char sbw_variable_types[" + "\n    + ".join(type_checks) + "];\n\n"
              + ("/* each family of variables <base>_1..<base>_N fills its array member <base>[N] */\n"
                 "typedef char sbw_array_lengths[" + "\n    && ".join(array_checks) + " ? 1 : -1];\n\n"
                 if array_checks else "")
              + "".join(c + "\n" for c in checks) + ("\n" if checks else "")
              + "/* name, type, causality, offset, size, start, start string, has_low, low_open, has_high, "
              "high_open, low, high,\n * choices, n_choices, allowed, group */\n"
              "const sbw_variable SBW_VARIABLES[SBW_N_VARIABLES] = {\n" + "\n".join(r for _, _, r in rows) + "\n};\n\n"
              f"const unsigned SBW_REAL_OUTPUTS[{max(n_real, 1)}] = {{"
              + ", ".join(str(v) if v >= 0 else "0" for v in real_outputs) + "};\n")
    return header, source
