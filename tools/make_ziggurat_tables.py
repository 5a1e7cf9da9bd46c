"""Write ``vehicle_models/csrc/sbw_ziggurat.h``: the tables of numpy's normal ziggurat, for sbw_rng.c.

    .venv/bin/python tools/make_ziggurat_tables.py [--check]

numpy's ``Generator.standard_normal`` is a 256-layer ziggurat (Marsaglia and Tsang, "The
Ziggurat Method for Generating Random Variables", J. Stat. Software 5(8), 2000) with the tail
at r = 3.6541528853610088 and layers of area v = 0.0049286732339746519 under
f(x) = exp(-x^2 / 2). Its layer edges are the recurrence

    x_0 = r,    x_i = sqrt(-2 log(f(x_{i-1}) + v / x_{i-1})),    i = 1 .. 254,

in double precision, read in reverse order (layer 0 is the base strip with the tail, layer 255
the top, whose edge is 0); the tables are then

    ki[i] = round(2^52 x_{i-1} / x_i)  (ki[0] = round(2^52 r f(r) / v)),
    wi[i] = x_i / 2^52                 (wi[0] = v / f(r) / 2^52),
    fi[i] = f(x_i).

A draw takes its layer from 8 random bits and a 52-bit magnitude m: it is m wi[i] at once when
m < ki[i], so the tables must be numpy's to the bit for the draws to be numpy's. The recurrence
runs towards the ill-conditioned top of the ziggurat, so one exp rounded the other way changes
every later layer; numpy's tables were made with a library whose exp returns, for exactly one
of the arguments met here, the double one unit in the last place above the correctly rounded
one (the exact value lies 0.498 units above the lower neighbour: nearly half-way).
``EXP_ROUNDED_UP`` reproduces that one rounding; everything else is this machine's libm, which
must round exp, log and sqrt correctly for these arguments (glibc does). The tables are written
as C99 hexadecimal literals, so the compiler reads them back exactly, and sbw_rng.c does not
depend on the target's libm to build them. ``tests/test_native_rng.py`` checks the draws
against numpy's and, with ``--check``, that the header is what this script writes.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / "vehicle_models" / "csrc" / "sbw_ziggurat.h"

LAYERS = 256
R = 3.6541528853610088
"""The start of the tail, numpy's ziggurat_nor_r."""
V = 0.0049286732339746519
"""The area of each layer (and of the base strip with the tail)."""
SCALE = 2.0**52
EXP_ROUNDED_UP = {float.fromhex("-0x1.8edbf8bb15d43p-2")}
"""Arguments whose exp numpy's table generator rounded to the upper neighbour (see above)."""


def _exp(a: float) -> float:
    e = math.exp(a)
    return math.nextafter(e, math.inf) if a in EXP_ROUNDED_UP else e


def _pdf(x: float) -> float:
    return _exp(-0.5 * x * x)


def tables() -> tuple[list[int], list[float], list[float]]:
    """(ki, wi, fi) as described in the module docstring."""
    x = [0.0] * LAYERS
    x[0] = R
    for i in range(1, LAYERS - 1):
        x[i] = math.sqrt(-2 * math.log(_pdf(x[i - 1]) + V / x[i - 1]))
    x.reverse()
    ki = [0] + [round(x[i - 1] / x[i] * SCALE) for i in range(1, LAYERS)]
    ki[0] = round(R * _pdf(R) / V * SCALE)
    wi = [xi / SCALE for xi in x]
    wi[0] = V / _pdf(R) / SCALE
    fi = [_pdf(xi) for xi in x]
    return ki, wi, fi


def _rows(items: list[str], per_row: int) -> str:
    return "\n".join("    " + " ".join(items[i:i + per_row]) for i in range(0, len(items), per_row))


def header() -> str:
    """The text of sbw_ziggurat.h."""
    ki, wi, fi = tables()
    return (
        "/*\n"
        " * The tables of numpy's 256-layer normal ziggurat (Generator.standard_normal), for sbw_rng.c.\n"
        " * Written by tools/make_ziggurat_tables.py, which explains them; do not edit.\n"
        " */\n"
        "#ifndef SBW_ZIGGURAT_H\n"
        "#define SBW_ZIGGURAT_H\n\n"
        "#include <stdint.h>\n\n"
        f"#define SBW_ZIG_R {R.hex()}     /* {R!r}, the start of the tail */\n"
        f"#define SBW_ZIG_INV_R {(1.0 / R).hex()}     /* 1 / SBW_ZIG_R */\n\n"
        "/* a 52-bit magnitude below ki[i] lies inside layer i's rectangle: the draw needs no further test */\n"
        f"static const uint64_t sbw_zig_ki[{LAYERS}] = {{\n"
        + _rows([f"0x{k:016x}ULL," for k in ki], 4) + "\n};\n\n"
        "/* the layer's width per unit of magnitude: a draw is magnitude * wi */\n"
        f"static const double sbw_zig_wi[{LAYERS}] = {{\n"
        + _rows([f"{w.hex()}," for w in wi], 3) + "\n};\n\n"
        "/* f(x) = exp(-x^2 / 2) at the layer's edge */\n"
        f"static const double sbw_zig_fi[{LAYERS}] = {{\n"
        + _rows([f"{f.hex()}," for f in fi], 3) + "\n};\n\n"
        "#endif /* SBW_ZIGGURAT_H */\n"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if the header differs from what this script writes")
    args = parser.parse_args(argv)
    text = header()
    if args.check:
        if OUT.read_text() != text:
            print(f"{OUT.name} is out of date: run tools/make_ziggurat_tables.py", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
