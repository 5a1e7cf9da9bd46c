"""Magic Formula tyre: pure-slip lateral force and aligning moment.

The equations are those of MF 5.2 (the PAC2002 form of MF-Tyre), restricted to pure lateral slip,
as printed in H. B. Pacejka, *Tyre and Vehicle Dynamics*, 2nd ed. (2006), Sect. 4.3.2, Eqs.
(4.E19)-(4.E49), with the MF 5.2 camber terms (PHY3, PVY3/PVY4, PKY3, QBZ4/QBZ5, QDZ3/QDZ4,
QDZ8/QDZ9, QHZ3/QHZ4) and without turn slip (all zeta = 1), inflation pressure or the speed
decay of friction (LMUV = 0). The coefficients follow the TIR file convention: ISO-W
(TYDEX W-axis) axes, in which a positive slip angle ``tan(alpha_iso) = Vcy / Vcx`` gives a negative
lateral force, so PKY1 < 0.

Sign convention of this module (the bench's, ISO 8855, z up)
------------------------------------------------------------
The bench uses the vehicle-dynamics slip angle ``alpha = -atan(Vcy / Vcx)`` (for a front wheel
``alpha_f = delta - (v + a r) / u``), for which ``alpha > 0`` gives ``fy > 0``. The force and moment
axes are the same as ISO-W (y to the left, z up), so the only mapping is the slip angle::

    alpha_iso = -alpha,    fy = Fy_MF(alpha_iso),    mz = Mz_MF(alpha_iso)

``mz`` is the moment about the wheel's z axis (up). For a small positive ``alpha``, ``fy > 0`` and
``mz ~= -t fy < 0`` (t > 0: pneumatic trail): the aligning moment turns the wheel so as to reduce
the slip. Camber (inclination) ``camber`` is ISO's, positive when the top of the wheel leans to the
wheel's left (+y), and is passed through unchanged.

Road friction
-------------
``mu`` is the road's friction relative to the surface the tyre was measured on (``mu = 1``
reproduces the file). It multiplies LMUY wherever LMUY appears (peak friction, vertical shift,
and the trail and residual-torque factors), so the cornering stiffness does not change with
``mu`` (MF 5.2 semantics).

Sign of PDY1
------------
The book's ISO set has PDY1 < 0 as well as PKY1 < 0, whereas ADAMS PAC2002 files have PDY1 > 0.
The lateral force does not depend on the sign of PDY1 (``D`` and ``B = K / (C D)`` flip together),
so both are accepted; :func:`peak_friction` returns ``|mu_y|``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache
from pathlib import Path

from vehicle_models.params import DATA_DIR, ParameterError, quantity, validate

DEFAULT_TIR = DATA_DIR / "pacejka2006_205_60R15.tir"
"""The shipped coefficient file: Pacejka (2006) Table A3.1, 205/60R15 (see its header)."""

_EPS_FORCE = 1e-6  # N, guard of C D in B = K / (C D) (Pacejka 2006, p. 185: "small epsilon")
_EPS_STIFF = 1e-6  # N/rad, guard of K_ya in S_Hf = S_Hy + S_Vy / K_ya
_TWO_OVER_PI = 2.0 / math.pi


TIRE_K_NAMES = (
    "fz0", "inv_fz0", "kya_fac", "inv_pky2fz0", "pky3", "pky4", "cy", "pdy1", "pdy2", "pdy3",
    "pey1", "pey2", "pey3", "pey4", "ley", "phy1", "phy2", "phy3", "pvy1", "pvy2", "pvy3", "pvy4",
    "lgay", "lgaz", "lmuy", "lky", "qbz1", "qbz2", "qbz3", "qbz4", "qbz5", "qbz9", "qbz10",
    "qcz1", "qdz1", "qdz2", "qdz3", "qdz4", "qdz6", "qdz7", "qdz8", "qdz9",
    "qez1", "qez2", "qez3", "qez4", "qez5", "qhz1", "qhz2", "qhz3", "qhz4", "r0", "dt_fac",
)  # fmt: skip
"""The layout of :attr:`MagicFormulaTire._k`, the hot path's constants: the coefficients with
their scaling factors applied (``cy = pcy1 lcy``, ``phy1 = phy1 lhy``, ``qdz6 = qdz6 lres``, ...)
and a few products (``kya_fac = pky1 Fz0' lky``, ``dt_fac = R0 / Fz0' ltr``). The compiled
kernel and the native plant index the vector by these names (``vehicle_models/csrc_gen.py``
writes them into ``csrc/sbw_plant_constants.h``); :func:`lateral_force_and_aligning_moment`
unpacks it in this order (``tests/test_native_vehicle.py`` checks that)."""


def _c(default: float, unit: str, doc: str, low: float | None, high: float | None,
       **kw: bool) -> float:
    """A float :func:`quantity` (short form for the coefficient table below)."""
    return quantity(float(default), unit, doc, low=low, high=high, **kw)


@dataclass(frozen=True)
class MagicFormulaTire:
    """MF 5.2 pure-lateral coefficients (TIR names in lower case), ISO-W sign convention.

    The defaults are the shipped file's values (:data:`DEFAULT_TIR`), so ``MagicFormulaTire()``
    equals :func:`default_tire`. Units: N, m, rad; ``"1"`` is dimensionless.
    """

    # general
    # (the lower bounds of fnomin and lfzo are the smallest meaningful values: a load sensitivity
    # relative to a nominal load below 1 N overflows the formula)
    fnomin: float = _c(4000.0, "N", "nominal wheel load Fz0", 1.0, 1e6)
    unloaded_radius: float = _c(0.313, "m", "unloaded tyre radius R0", 0.0, 5.0, low_open=True)
    # scaling factors
    lfzo: float = _c(1.0, "1", "scale factor of the nominal load", 0.01, 10.0)
    lcy: float = _c(1.0, "1", "scale factor of the Fy shape factor", 0.0, 10.0, low_open=True)
    lmuy: float = _c(1.0, "1", "scale factor of the peak friction mu_y", 0.0, 10.0, low_open=True)
    ley: float = _c(1.0, "1", "scale factor of the Fy curvature", 0.0, 10.0)
    lky: float = _c(1.0, "1", "scale factor of the cornering stiffness", 0.0, 10.0, low_open=True)
    lhy: float = _c(1.0, "1", "scale factor of the Fy horizontal shift", 0.0, 10.0)
    lvy: float = _c(1.0, "1", "scale factor of the Fy vertical shift", 0.0, 10.0)
    lgay: float = _c(1.0, "1", "scale factor of camber for Fy", 0.0, 10.0)
    ltr: float = _c(1.0, "1", "scale factor of the peak pneumatic trail", 0.0, 10.0)
    lres: float = _c(1.0, "1", "scale factor of the residual torque offset", 0.0, 10.0)
    lgaz: float = _c(1.0, "1", "scale factor of camber for Mz", 0.0, 10.0)
    # lateral force
    pcy1: float = _c(1.193, "1", "shape factor Cfy", 0.0, 2.0, low_open=True)
    pdy1: float = _c(-0.990, "1", "lateral friction mu_y at Fz0 (non-zero, either sign)", -3.0, 3.0)
    pdy2: float = _c(0.145, "1", "variation of friction mu_y with load", -3.0, 3.0)
    pdy3: float = _c(-11.23, "1/rad2", "variation of friction mu_y with camber squared", -100, 100)
    pey1: float = _c(-1.003, "1", "lateral curvature Efy at Fz0", -100.0, 1.0)
    pey2: float = _c(-0.537, "1", "variation of curvature Efy with load", -100.0, 100.0)
    pey3: float = _c(-0.083, "1", "zero-order camber dependency of curvature Efy", -1e3, 1e3)
    pey4: float = _c(-4.787, "1/rad", "variation of curvature Efy with camber", -1e3, 1e3)
    pky1: float = _c(-14.95, "1", "maximum of Kya/Fz0 (negative in ISO-W)", -500.0, 0.0,
                     high_open=True)
    pky2: float = _c(2.130, "1", "load at which Kya is maximal, per Fz0", 0.0, 100.0,
                     low_open=True)
    pky3: float = _c(-0.028, "1/rad", "variation of Kya/Fz0 with camber", -10.0, 10.0)
    pky4: float = _c(2.0, "1", "exponent of the Kya load curve (MF 5.2: 2)", 0.0, 10.0,
                     low_open=True)
    phy1: float = _c(0.003, "rad", "horizontal shift SHy at Fz0", -0.5, 0.5)
    phy2: float = _c(-0.001, "rad", "variation of shift SHy with load", -0.5, 0.5)
    phy3: float = _c(0.0, "1", "variation of shift SHy with camber", -10.0, 10.0)
    pvy1: float = _c(0.045, "1", "vertical shift SVy/Fz at Fz0", -1.0, 1.0)
    pvy2: float = _c(-0.024, "1", "variation of shift SVy/Fz with load", -1.0, 1.0)
    pvy3: float = _c(-0.532, "1/rad", "variation of shift SVy/Fz with camber", -10.0, 10.0)
    pvy4: float = _c(0.039, "1/rad", "variation of SVy/Fz with camber and load", -10.0, 10.0)
    pty1: float = _c(2.1439, "1", "peak lateral relaxation length sigma_alpha/R0", 0.0, 20.0,
                     low_open=True)
    pty2: float = _c(1.9829, "1", "load at which sigma_alpha is maximal, per Fz0", 0.0, 20.0,
                     low_open=True)
    # aligning moment
    qbz1: float = _c(8.964, "1", "trail slope factor Bpt at Fz0", 0.0, 100.0, low_open=True)
    qbz2: float = _c(-1.106, "1", "variation of slope Bpt with load", -100.0, 100.0)
    qbz3: float = _c(-0.842, "1", "variation of slope Bpt with load squared", -100.0, 100.0)
    qbz4: float = _c(0.0, "1/rad", "variation of slope Bpt with camber", -100.0, 100.0)
    qbz5: float = _c(-0.227, "1/rad", "variation of slope Bpt with |camber|", -100.0, 100.0)
    qbz9: float = _c(18.47, "1", "slope factor Br of the residual torque", -100.0, 100.0)
    qbz10: float = _c(0.0, "1", "slope factor Br of the residual torque, By Cy part", -100, 100)
    qcz1: float = _c(1.180, "1", "shape factor Cpt of the pneumatic trail", 0.0, 3.0,
                     low_open=True)
    qdz1: float = _c(0.100, "1", "peak trail Dpt/R0 at Fz0", 0.0, 2.0, low_open=True)
    qdz2: float = _c(-0.001, "1", "variation of peak trail with load", -2.0, 2.0)
    qdz3: float = _c(0.007, "1/rad", "variation of peak trail with camber", -100.0, 100.0)
    qdz4: float = _c(13.05, "1/rad2", "variation of peak trail with camber squared", -1e3, 1e3)
    qdz6: float = _c(-0.008, "1", "peak residual torque Dmr/(Fz R0)", -1.0, 1.0)
    qdz7: float = _c(0.0, "1", "variation of residual torque with load", -1.0, 1.0)
    qdz8: float = _c(-0.296, "1/rad", "variation of residual torque with camber", -10.0, 10.0)
    qdz9: float = _c(-0.009, "1/rad", "variation of residual torque with camber, load", -10, 10)
    qez1: float = _c(-1.609, "1", "trail curvature Ept at Fz0", -100.0, 1.0)
    qez2: float = _c(-0.359, "1", "variation of curvature Ept with load", -100.0, 100.0)
    qez3: float = _c(0.0, "1", "variation of curvature Ept with load squared", -100.0, 100.0)
    qez4: float = _c(0.174, "1", "variation of curvature Ept with sign of alpha_t", -100, 100)
    qez5: float = _c(-0.896, "1/rad", "variation of Ept with camber and sign of alpha_t", -100,
                     100)
    qhz1: float = _c(0.007, "rad", "trail horizontal shift SHt at Fz0", -0.5, 0.5)
    qhz2: float = _c(-0.002, "rad", "variation of shift SHt with load", -0.5, 0.5)
    qhz3: float = _c(0.147, "1", "variation of shift SHt with camber", -10.0, 10.0)
    qhz4: float = _c(0.004, "1", "variation of shift SHt with camber and load", -10.0, 10.0)

    def __post_init__(self) -> None:
        validate(self)
        if self.pdy1 == 0.0:
            raise ParameterError("pdy1", self.pdy1, "[-3.0, 3.0] excluding 0")
        # Constants of the hot path, computed once (not a dataclass field: not compared,
        # not in repr; rebuilt by dataclasses.replace, carried along by copy and pickle).
        fz0 = self.fnomin * self.lfzo
        k = {
            "fz0": fz0, "inv_fz0": 1.0 / fz0,
            "kya_fac": self.pky1 * fz0 * self.lky, "inv_pky2fz0": 1.0 / (self.pky2 * fz0),
            "pky3": self.pky3, "pky4": self.pky4,
            "cy": self.pcy1 * self.lcy, "pdy1": self.pdy1, "pdy2": self.pdy2, "pdy3": self.pdy3,
            "pey1": self.pey1, "pey2": self.pey2, "pey3": self.pey3, "pey4": self.pey4, "ley": self.ley,
            "phy1": self.phy1 * self.lhy, "phy2": self.phy2 * self.lhy, "phy3": self.phy3,
            "pvy1": self.pvy1 * self.lvy, "pvy2": self.pvy2 * self.lvy, "pvy3": self.pvy3, "pvy4": self.pvy4,
            "lgay": self.lgay, "lgaz": self.lgaz, "lmuy": self.lmuy, "lky": self.lky,
            "qbz1": self.qbz1, "qbz2": self.qbz2, "qbz3": self.qbz3, "qbz4": self.qbz4, "qbz5": self.qbz5,
            "qbz9": self.qbz9, "qbz10": self.qbz10,
            "qcz1": self.qcz1, "qdz1": self.qdz1, "qdz2": self.qdz2, "qdz3": self.qdz3, "qdz4": self.qdz4,
            "qdz6": self.qdz6 * self.lres, "qdz7": self.qdz7 * self.lres, "qdz8": self.qdz8, "qdz9": self.qdz9,
            "qez1": self.qez1, "qez2": self.qez2, "qez3": self.qez3, "qez4": self.qez4, "qez5": self.qez5,
            "qhz1": self.qhz1, "qhz2": self.qhz2, "qhz3": self.qhz3, "qhz4": self.qhz4,
            "r0": self.unloaded_radius, "dt_fac": self.unloaded_radius / fz0 * self.ltr,
        }  # fmt: skip
        object.__setattr__(self, "_k", tuple(k[name] for name in TIRE_K_NAMES))


def lateral_force_and_aligning_moment(
    tire: MagicFormulaTire, alpha: float, fz: float, mu: float, camber: float = 0.0
) -> tuple[float, float]:
    """Pure-slip lateral force and aligning moment of one tyre (MF 5.2).

    Parameters
    ----------
    tire
        Magic Formula coefficients (ISO-W convention, as in TIR files).
    alpha
        Slip angle, rad, bench convention: ``alpha > 0`` gives ``fy > 0`` (``alpha = -alpha_iso``).
        Valid for ``|alpha| < pi/2`` (rolling forward); the MF slip is ``tan(alpha)``.
    fz
        Wheel load, N; ``fz <= 0`` (wheel off the ground) returns ``(0.0, 0.0)``.
    mu
        Road friction relative to the tyre's test surface; multiplies LMUY. ``mu <= 0`` returns
        ``(0.0, 0.0)``.
    camber
        Inclination angle, rad (ISO); the MF uses ``sin(camber)``.

    Returns
    -------
    fy, mz
        Lateral force along the wheel's y axis (left), N, and aligning moment about its z axis
        (up), N m. For small ``alpha > 0``: ``fy > 0``, ``mz < 0``.
    """
    if fz <= 0.0 or mu <= 0.0:
        return 0.0, 0.0
    (fz0, inv_fz0, kya_fac, inv_pky2fz0, pky3, pky4, cy, pdy1, pdy2, pdy3,
     pey1, pey2, pey3, pey4, ley, phy1, phy2, phy3, pvy1, pvy2, pvy3, pvy4,
     lgay, lgaz, lmuy, lky, qbz1, qbz2, qbz3, qbz4, qbz5, qbz9, qbz10,
     qcz1, qdz1, qdz2, qdz3, qdz4, qdz6, qdz7, qdz8, qdz9,
     qez1, qez2, qez3, qez4, qez5, qhz1, qhz2, qhz3, qhz4, r0, dt_fac) = tire._k

    a = -math.tan(alpha)  # alpha* = tan(alpha_iso), Eq. (4.E3)
    cos_a = math.cos(alpha)  # cos(alpha') for forward rolling, Eq. (4.E6)
    dfz = (fz - fz0) * inv_fz0  # (4.E2)
    lmu = lmuy * mu
    if camber == 0.0:
        gy = gz = 0.0
    else:
        s = math.sin(camber)
        gy = s * lgay
        gz = s * lgaz

    # lateral force, pure slip (4.E19)-(4.E30), MF 5.2 camber terms
    kya = kya_fac * math.sin(pky4 * math.atan(fz * inv_pky2fz0)) * (1.0 - pky3 * abs(gy))
    shy = phy1 + phy2 * dfz + phy3 * gy
    svy = fz * (pvy1 + pvy2 * dfz + (pvy3 + pvy4 * dfz) * gy) * lmu
    ay = a + shy
    dy = (pdy1 + pdy2 * dfz) * (1.0 - pdy3 * gy * gy) * lmu * fz
    ey = (pey1 + pey2 * dfz) * (1.0 - (pey3 + pey4 * gy) * (1.0 if ay >= 0.0 else -1.0)) * ley
    if ey > 1.0:
        ey = 1.0
    cd = cy * dy
    by = kya / (cd + _EPS_FORCE if cd >= 0.0 else cd - _EPS_FORCE)
    x = by * ay
    fy = dy * math.sin(cy * math.atan(x - ey * (x - math.atan(x)))) + svy

    # aligning moment, pure slip (4.E31)-(4.E49)
    at = a + qhz1 + qhz2 * dfz + (qhz3 + qhz4 * dfz) * gz
    ar = ay + svy / (kya - _EPS_STIFF if kya < 0.0 else kya + _EPS_STIFF)
    bt = (qbz1 + (qbz2 + qbz3 * dfz) * dfz) * (1.0 + qbz4 * gz + qbz5 * abs(gz)) * lky / lmu
    dt = fz * (qdz1 + qdz2 * dfz) * (1.0 + (qdz3 + qdz4 * gz) * gz) * dt_fac
    xt = bt * at
    et = (qez1 + (qez2 + qez3 * dfz) * dfz) * (
        1.0 + (qez4 + qez5 * gz) * _TWO_OVER_PI * math.atan(xt * qcz1))
    if et > 1.0:
        et = 1.0
    trail = dt * math.cos(qcz1 * math.atan(xt - et * (xt - math.atan(xt)))) * cos_a
    br = qbz9 * lky / lmu + qbz10 * by * cy
    dr = fz * (qdz6 + qdz7 * dfz + (qdz8 + qdz9 * dfz) * gz) * r0 * lmu
    mzr = dr * math.cos(math.atan(br * ar)) * cos_a
    return fy, mzr - trail * fy


def cornering_stiffness(tire: MagicFormulaTire, fz: float) -> float:
    """Cornering stiffness ``d fy / d alpha`` at ``alpha = 0``, zero camber, N/rad (positive).

    ``-K_ya`` of MF 5.2 (Eq. 4.E25 with PKY4 = 2): ``-PKY1 Fz0' sin(PKY4 atan(Fz/(PKY2 Fz0')))
    LKY``. Independent of ``mu``. Returns 0 for ``fz <= 0``.
    """
    if fz <= 0.0:
        return 0.0
    k = tire._k
    return -k[2] * math.sin(k[5] * math.atan(fz * k[3]))


def peak_friction(tire: MagicFormulaTire, fz: float, mu: float) -> float:
    """Peak lateral friction coefficient ``|mu_y(fz)| mu`` at zero camber (Eq. 4.E23).

    ``|PDY1 + PDY2 dfz| LMUY mu``: the peak of ``|fy - S_Vy|`` over ``alpha`` is this times
    ``fz`` (when PCY1 > 1, so that the sine reaches 1).
    """
    dfz = (fz - tire._k[0]) * tire._k[1]
    return abs(tire.pdy1 + tire.pdy2 * dfz) * tire.lmuy * mu


def peak_lateral_force(tire: MagicFormulaTire, fz: float, mu: float) -> float:
    """Magic-Formula peak factor ``|D_y| = |mu_y(fz)| mu fz`` at zero camber (Eq. 4.E22), N; 0 for ``fz <= 0``.

    Half the span ``max fy - min fy`` over slip angle (the sine reaches +-1 when PCY1 > 1); the
    vertical shift S_Vy moves both extremes alike.
    """
    if fz <= 0.0:
        return 0.0
    return peak_friction(tire, fz, mu) * fz


def relaxation_length(tire: MagicFormulaTire, fz: float) -> float:
    """Lateral relaxation length sigma_alpha at zero camber, m (MF 5.2 / PAC2002).

    ``PTY1 sin(2 atan(Fz / (PTY2 Fz0'))) R0 LFZO``. Returns 0 for ``fz <= 0``.
    """
    if fz <= 0.0:
        return 0.0
    fz0 = tire._k[0]
    return (tire.pty1 * math.sin(2.0 * math.atan(fz / (tire.pty2 * fz0)))
            * tire.unloaded_radius * tire.lfzo)


# --------------------------------------------------------------------------- TIR files

_DEFAULT_ONE = frozenset({"lfzo", "lcy", "lmuy", "ley", "lky", "lhy", "lvy", "lgay", "ltr",
                          "lres", "lgaz"})
"""Scaling factors: one when the file does not list them (MF-Tyre convention)."""
_DEFAULT_ZERO = frozenset({"phy3", "qbz4", "qbz10"})
"""Coefficients that some MF versions do not have (e.g. Pacejka 2006 Table A3.1 has no PHY3,
QBZ4): zero when absent."""
_DEFAULT_OTHER = {"pky4": 2.0, "pty1": 2.1439, "pty2": 1.9829}
"""PKY4 is fixed at 2 in MF 5.2. PTY1/PTY2: MSC.ADAMS' sample PAC2002 passenger-car tyre, the
documented fallback when a file has no relaxation coefficients (see the shipped file's header)."""
_SI_UNITS = {"LENGTH": {"meter", "m"}, "FORCE": {"newton", "n"},
             "ANGLE": {"radian", "radians", "rad"}}


def parse_tir(text: str) -> dict[str, float | str]:
    """Parse TIR text into ``{KEY: value}`` (keys upper case, numbers as float).

    Sections (``[NAME]``) are flattened; ``$`` starts a comment, lines starting with ``!`` or
    ``$`` are comments, quoted values are strings, lines without ``=`` (table rows) are skipped.
    """
    out: dict[str, float | str] = {}
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line[0] in "!$[{":
            continue
        key, sep, rest = line.partition("=")
        if not sep:
            continue
        rest = rest.strip()
        if rest[:1] in ("'", '"'):
            end = rest.find(rest[0], 1)
            value: float | str = rest[1:end] if end > 0 else rest[1:]
        else:
            token = rest.split("$", 1)[0].strip()
            try:
                value = float(token)
            except ValueError:
                value = token
        out[key.strip().upper()] = value
    return out


def read_tir(path: str | Path) -> MagicFormulaTire:
    """Read a TIR (tyre property) file into a :class:`MagicFormulaTire`.

    Keys are case-insensitive and unknown keys are ignored. Missing scaling factors are 1; PHY3,
    QBZ4, QBZ10 are 0 and PKY4 is 2 when absent; PTY1/PTY2 fall back to the documented defaults
    of :data:`_DEFAULT_OTHER`. Any other missing coefficient is an error.

    Raises
    ------
    ValueError
        A needed coefficient is missing or not a number, or the file's units are not SI; the
        message names the key and the file.
    ParameterError
        A coefficient is outside its allowed range (the message names it and the file).
    """
    path = Path(path)
    values = parse_tir(path.read_text(encoding="utf-8", errors="replace"))
    for key, accepted in _SI_UNITS.items():
        unit = values.get(key)
        if unit is not None and str(unit).strip().lower() not in accepted:
            raise ValueError(f"{path}: [UNITS] {key} = {unit!r} is not supported (SI only)")
    kwargs: dict[str, float] = {}
    for f in fields(MagicFormulaTire):
        key = f.name.upper()
        if key in values:
            value = values[key]
            if not isinstance(value, float):
                raise ValueError(f"{path}: {key} = {value!r} is not a number")
            kwargs[f.name] = value
        elif f.name in _DEFAULT_ONE:
            kwargs[f.name] = 1.0
        elif f.name in _DEFAULT_ZERO:
            kwargs[f.name] = 0.0
        elif f.name in _DEFAULT_OTHER:
            kwargs[f.name] = _DEFAULT_OTHER[f.name]
        else:
            raise ValueError(f"{path}: required Magic Formula coefficient {key} is missing")
    try:
        return MagicFormulaTire(**kwargs)
    except ParameterError as err:
        raise ParameterError(err.name, err.value, f"{err.allowed} (in {path})") from None


@lru_cache(maxsize=1)
def default_tire() -> MagicFormulaTire:
    """The shipped tyre, :data:`DEFAULT_TIR` (Pacejka 2006, Table A3.1, 205/60R15)."""
    return read_tir(DEFAULT_TIR)
