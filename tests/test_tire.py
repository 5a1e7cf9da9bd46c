"""Tests of the Magic Formula tyre (vehicle_models.tire) against independent answers."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle

import numpy as np
import pytest

from vehicle_models.params import ParameterError
from vehicle_models.tire import (
    DEFAULT_TIR,
    MagicFormulaTire,
    cornering_stiffness,
    default_tire,
    lateral_force_and_aligning_moment,
    parse_tir,
    peak_friction,
    read_tir,
    relaxation_length,
)

LOADS = (1500.0, 2900.0, 4000.0, 6000.0)
MUS = (0.2, 0.5, 0.8, 1.0)


def no_shifts(tire: MagicFormulaTire) -> MagicFormulaTire:
    """A copy without the terms that break odd symmetry in alpha (at zero camber).

    Those are the shifts SHy (PHY*), SVy (PVY*), SHt (QHZ*), the sign-of-slip curvature terms
    PEY3 (of Fy) and QEZ4 (of the trail) and the residual torque Mzr (QDZ6..9), which is even
    in alpha.
    """
    zero = ("phy1", "phy2", "phy3", "pvy1", "pvy2", "pvy3", "pvy4", "pey3", "qez4",
            "qhz1", "qhz2", "qhz3", "qhz4", "qdz6", "qdz7", "qdz8", "qdz9")
    return dataclasses.replace(tire, **dict.fromkeys(zero, 0.0))


def sweep(tire, alphas, fz, mu, camber=0.0):
    out = np.array([lateral_force_and_aligning_moment(tire, float(a), fz, mu, camber)
                    for a in alphas])
    return out[:, 0], out[:, 1]


# ----------------------------------------------------------------------- default tyre


def test_default_tire_is_the_shipped_file_and_the_dataclass_defaults():
    tire = default_tire()
    assert tire == MagicFormulaTire()
    assert tire.fnomin == 4000.0 and tire.unloaded_radius == 0.313
    # a few Table A3.1 values, as transcribed in the file
    assert (tire.pcy1, tire.pdy1, tire.pky1, tire.pky2) == (1.193, -0.990, -14.95, 2.130)
    assert (tire.qbz1, tire.qcz1, tire.qdz1, tire.qez1) == (8.964, 1.180, 0.100, -1.609)
    header = DEFAULT_TIR.read_text()
    assert "Table A3.1" in header and "205/60R15" in header


def test_small_slip_signs_follow_the_bench_convention():
    tire = default_tire()
    fy, mz = lateral_force_and_aligning_moment(tire, math.radians(2.0), 2900.0, 1.0)
    assert fy > 0.0 and mz < 0.0
    fy, mz = lateral_force_and_aligning_moment(tire, math.radians(-2.0), 2900.0, 1.0)
    assert fy < 0.0 and mz > 0.0


def test_zero_or_negative_load_and_tiny_load():
    tire = default_tire()
    assert lateral_force_and_aligning_moment(tire, 0.1, 0.0, 1.0) == (0.0, 0.0)
    assert lateral_force_and_aligning_moment(tire, 0.1, -50.0, 1.0) == (0.0, 0.0)
    fy, mz = lateral_force_and_aligning_moment(tire, 0.1, 1e-9, 1.0)
    assert math.isfinite(fy) and math.isfinite(mz) and abs(fy) < 1e-6 and abs(mz) < 1e-6
    assert cornering_stiffness(tire, 0.0) == 0.0 and relaxation_length(tire, -1.0) == 0.0


# --------------------------------------------------------------------- peak force, mu


@pytest.mark.parametrize("mu", MUS)
@pytest.mark.parametrize("fz", LOADS)
def test_peak_lateral_force_is_mu_times_d(fz, mu):
    """D = |mu_y| Fz with mu_y = (PDY1 + PDY2 dfz) LMUY (Eq. 4.E22-23), scaled by the road mu.

    With the shifts present the curve is offset by SVy, so (max - min) / 2 is compared with
    mu D; with the shifts removed the maximum itself is.
    """
    tire = default_tire()
    alphas = np.radians(np.linspace(-45.0, 45.0, 18001))
    expected = peak_friction(tire, fz, mu) * fz
    assert expected == pytest.approx(mu * abs(tire.pdy1 + tire.pdy2 * (fz / 4000.0 - 1.0)) * fz)
    fy, _ = sweep(tire, alphas, fz, mu)
    assert 0 < fy.argmax() < len(alphas) - 1 and 0 < fy.argmin() < len(alphas) - 1
    assert (fy.max() - fy.min()) / 2.0 == pytest.approx(expected, rel=0.01)
    fy0, _ = sweep(no_shifts(tire), alphas, fz, mu)
    assert fy0.max() == pytest.approx(expected, rel=0.01)
    assert -fy0.min() == pytest.approx(expected, rel=0.01)


def test_cornering_stiffness_does_not_depend_on_mu():
    tire = no_shifts(default_tire())
    h = 1e-6
    for mu in MUS:
        slope = (lateral_force_and_aligning_moment(tire, h, 4000.0, mu)[0]
                 - lateral_force_and_aligning_moment(tire, -h, 4000.0, mu)[0]) / (2 * h)
        assert slope == pytest.approx(cornering_stiffness(tire, 4000.0), rel=1e-4)


def test_load_sensitivity_of_friction():
    tire = default_tire()
    # Table A3.1: PDY1 = -0.990 < 0, PDY2 = 0.145 > 0, so |mu_y| = 0.990 - 0.145 dfz falls
    assert tire.pdy1 < 0.0 < tire.pdy2
    mus = [peak_friction(tire, fz, 1.0) for fz in LOADS]
    assert all(b < a for a, b in zip(mus, mus[1:], strict=False))
    assert peak_friction(tire, 4000.0, 1.0) == pytest.approx(0.990)
    assert peak_friction(tire, 4000.0, 0.5) == pytest.approx(0.495)


# ------------------------------------------------------------------ aligning moment


@pytest.mark.parametrize("mu", MUS)
@pytest.mark.parametrize("fz", LOADS)
def test_aligning_moment_peaks_before_force_and_falls_past_it(fz, mu):
    tire = default_tire()
    alphas = np.radians(np.linspace(0.0, 30.0, 6001))
    fy, mz = sweep(tire, alphas, fz, mu)
    i_force = int(fy.argmax())
    i_moment = int(np.abs(mz).argmax())
    assert mz[i_moment] < 0.0
    assert alphas[i_moment] < 0.5 * alphas[i_force]
    # from the moment peak on, -mz falls monotonically up to the force peak and beyond it up
    # to 15 deg (mz may cross zero there: the trail turns negative since QCZ1 > 1)
    stop = int(np.searchsorted(alphas, math.radians(15.0))) + 1
    stop = max(stop, i_force + 1)
    assert np.all(np.diff(mz[i_moment:stop]) > 0.0)
    assert abs(mz[i_force]) < 0.25 * abs(mz[i_moment])


def test_pneumatic_trail_at_small_slip():
    """mz ~= -t fy for small slip, with t = Dt = QDZ1 R0 Fz/Fz0 at Fz0 (Eq. 4.E42-43)."""
    tire = no_shifts(default_tire())
    fy, mz = lateral_force_and_aligning_moment(tire, 1e-4, 4000.0, 1.0)
    assert -mz / fy == pytest.approx(tire.qdz1 * tire.unloaded_radius, rel=1e-3)


# ------------------------------------------------------------ stiffness, symmetry


@pytest.mark.parametrize("fz", LOADS)
def test_slope_at_zero_equals_cornering_stiffness(fz):
    tire = dataclasses.replace(default_tire(), phy1=0.0, phy2=0.0, pvy1=0.0, pvy2=0.0)
    h = 1e-5
    slope = (lateral_force_and_aligning_moment(tire, h, fz, 1.0)[0]
             - lateral_force_and_aligning_moment(tire, -h, fz, 1.0)[0]) / (2 * h)
    assert slope == pytest.approx(cornering_stiffness(tire, fz), rel=1e-3)
    # independent closed form, Eq. (4.E25) with PKY4 = 2, sign turned to the bench's
    expected = 14.95 * 4000.0 * math.sin(2.0 * math.atan(fz / (2.130 * 4000.0)))
    assert cornering_stiffness(tire, fz) == pytest.approx(expected, rel=1e-12)


def test_odd_symmetry_without_shifts():
    tire = no_shifts(default_tire())
    alphas = np.radians(np.linspace(0.0, 25.0, 251))
    fy_p, mz_p = sweep(tire, alphas, 3500.0, 0.8)
    fy_n, mz_n = sweep(tire, -alphas, 3500.0, 0.8)
    np.testing.assert_allclose(fy_n, -fy_p, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(mz_n, -mz_p, rtol=1e-12, atol=1e-9)
    # the default tyre is not odd (conicity / ply steer): the test above can fail
    fy_d, _ = sweep(default_tire(), np.array([0.02, -0.02]), 3500.0, 0.8)
    assert abs(fy_d[0] + fy_d[1]) > 10.0


def test_relaxation_length():
    tire = default_tire()
    # MF 5.2: PTY1 sin(2 atan(Fz / (PTY2 Fz0))) R0
    expected = 2.1439 * math.sin(2.0 * math.atan(3000.0 / (1.9829 * 4000.0))) * 0.313
    assert relaxation_length(tire, 3000.0) == pytest.approx(expected, rel=1e-12)
    assert 0.3 < relaxation_length(tire, 3000.0) < relaxation_length(tire, 4000.0) < 0.7


# ------------------------------------------------------------------- copy, validation


def test_copy_pickle_replace_keep_behaviour():
    tire = default_tire()
    ref = lateral_force_and_aligning_moment(tire, 0.05, 3000.0, 0.7)
    for other in (copy.deepcopy(tire), pickle.loads(pickle.dumps(tire))):
        assert other == tire
        assert lateral_force_and_aligning_moment(other, 0.05, 3000.0, 0.7) == ref
    stiffer = dataclasses.replace(tire, lky=2.0)
    assert cornering_stiffness(stiffer, 3000.0) == pytest.approx(
        2.0 * cornering_stiffness(tire, 3000.0))


@pytest.mark.parametrize(
    ("name", "value"),
    [("fnomin", -1.0), ("fnomin", 0.0), ("fnomin", math.nan), ("pcy1", 2.5), ("pcy1", 0.0),
     ("pdy1", 0.0), ("pky1", 5.0), ("qdz1", math.inf), ("lmuy", 0.0)],
)
def test_bad_coefficient_raises_parameter_error_naming_it(name, value):
    with pytest.raises(ParameterError, match=name):
        dataclasses.replace(default_tire(), **{name: value})


# ------------------------------------------------------------------------ TIR files

SMALL_TIR = """[MDI_HEADER]
FILE_TYPE = 'tir'
$ comment line
! : COMMENT : another comment style
[UNITS]
LENGTH = 'meter'
FORCE  = 'newton'
ANGLE  = 'radians'
[DIMENSION]
unloaded_radius = 0.30            $ lower case key
[VERTICAL]
FNOMIN = 4500.0
[SHAPE]
{radial width}
 1.0    0.0
[LATERAL_COEFFICIENTS]
PCY1 = 1.3 $shape
PDY1 = 1.1
PDY2 = -0.1
PDY3 = 0
PEY1 = -0.5
PEY2 = 0
PEY3 = 0
PEY4 = 0
PKY1 = -20
PKY2 = 1.8
PKY3 = 0
PHY1 = 0.001
PHY2 = 0
PVY1 = 0.01
PVY2 = 0
PVY3 = 0
PVY4 = 0
UNKNOWN_KEY = 12.5
NAME_STRING = 'with $ inside'
[ALIGNING_COEFFICIENTS]
QBZ1 = 10
QBZ2 = 0
QBZ3 = 0
QBZ5 = 0
QBZ9 = 10
QCZ1 = 1.1
QDZ1 = 0.09
QDZ2 = 0
QDZ3 = 0
QDZ4 = 0
QDZ6 = 0
QDZ7 = 0
QDZ8 = 0
QDZ9 = 0
QEZ1 = -1
QEZ2 = 0
QEZ3 = 0
QEZ4 = 0
QEZ5 = 0
QHZ1 = 0
QHZ2 = 0
QHZ3 = 0
QHZ4 = 0
"""


def test_read_tir_round_trip(tmp_path):
    path = tmp_path / "small.tir"
    path.write_text(SMALL_TIR)
    tire = read_tir(path)
    assert tire.fnomin == 4500.0 and tire.unloaded_radius == 0.30
    assert tire.pcy1 == 1.3 and tire.pky1 == -20.0 and tire.qcz1 == 1.1
    assert tire.lmuy == 1.0 and tire.phy3 == 0.0 and tire.qbz4 == 0.0 and tire.pky4 == 2.0
    assert (tire.pty1, tire.pty2) == (2.1439, 1.9829)  # documented fallback
    assert parse_tir(SMALL_TIR)["NAME_STRING"] == "with $ inside"
    # write the tyre back out as TIR text and read it again
    lines = [f"{f.name.upper()} = {getattr(tire, f.name)!r}"
             for f in dataclasses.fields(MagicFormulaTire)]
    again = tmp_path / "again.tir"
    again.write_text("[ALL]\n" + "\n".join(lines) + "\n")
    assert read_tir(again) == tire


def test_read_tir_missing_key_names_key_and_file(tmp_path):
    path = tmp_path / "broken.tir"
    path.write_text(SMALL_TIR.replace("PKY2 = 1.8\n", ""))
    with pytest.raises(ValueError, match=r"PKY2") as info:
        read_tir(path)
    assert "broken.tir" in str(info.value)


def test_read_tir_bad_value_names_key_and_file(tmp_path):
    path = tmp_path / "bad.tir"
    path.write_text(SMALL_TIR.replace("FNOMIN = 4500.0", "FNOMIN = -1"))
    with pytest.raises(ParameterError, match=r"fnomin.*bad\.tir"):
        read_tir(path)
    path.write_text(SMALL_TIR.replace("PCY1 = 1.3", "PCY1 = abc"))
    with pytest.raises(ValueError, match=r"bad\.tir.*PCY1"):
        read_tir(path)
    path.write_text(SMALL_TIR.replace("LENGTH = 'meter'", "LENGTH = 'mm'"))
    with pytest.raises(ValueError, match="LENGTH"):
        read_tir(path)


# ------------------------------------------------------- CommonRoad vehiclemodels check


def commonroad():
    tire_model = pytest.importorskip("vehiclemodels.utils.tire_model")
    from vehiclemodels.parameters_vehicle2 import parameters_vehicle2

    return tire_model, parameters_vehicle2().tire


def commonroad_as_mf(p, fz: float, *, shifts_sign: float = 1.0) -> MagicFormulaTire:
    """CommonRoad's lateral coefficients in a MagicFormulaTire that reproduces them at ``fz``.

    CommonRoad's formula_lateral (vehiclemodels/utils/tire_model.py) differs from MF 5.2 by
    design in two places, pinned down here and in the tests below:

    * it has no nominal load: K_y = PKY1 Fz ("simplify K_y0 to p_ky1 F_z") and no dfz terms.
      MF 5.2's K_ya = PKY1 Fz0 sin(2 atan(Fz / (PKY2 Fz0))) equals it at Fz = Fz0 if PKY2 = 1,
      so the tyre is built with FNOMIN = fz and PKY2 = 1;
    * its shifts are multiplied by sign(camber): S_Hy = sgn(g) (PHY1 + PHY3 |g|) and
      S_Vy = sgn(g) Fz (PVY1 + PVY3 |g|). They vanish at zero camber and PHY1, PVY1 flip sign
      for negative camber (``shifts_sign``).

    Its slip and camber are MF 5.2's alpha* = tan(alpha_iso) and gamma* = sin(gamma): it is
    called with those. Its sign convention is ISO-W (p_ky1 = -21.92 < 0, alpha used as given).
    """
    return MagicFormulaTire(
        fnomin=fz, pcy1=p.p_cy1, pdy1=p.p_dy1, pdy2=0.0, pdy3=p.p_dy3,
        pey1=p.p_ey1, pey2=0.0, pey3=0.0, pey4=0.0,
        pky1=p.p_ky1, pky2=1.0, pky3=0.0,
        phy1=shifts_sign * p.p_hy1, phy2=0.0, phy3=p.p_hy3,
        pvy1=shifts_sign * p.p_vy1, pvy2=0.0, pvy3=p.p_vy3, pvy4=0.0,
    )


@pytest.mark.parametrize("camber", [0.05, -0.04])
@pytest.mark.parametrize("fz", [1800.0, 2900.0, 4300.0, 6500.0])
def test_lateral_force_matches_commonroad(fz, camber):
    tire_model, p = commonroad()
    tire = commonroad_as_mf(p, fz, shifts_sign=math.copysign(1.0, camber))
    alphas = np.radians(np.linspace(-20.0, 20.0, 81))
    ours, _ = sweep(tire, alphas, fz, 1.0, camber)
    theirs = np.array([tire_model.formula_lateral(-math.tan(a), math.sin(camber), fz, p)[0]
                       for a in alphas])
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-6 * np.abs(theirs).max())
    assert np.abs(theirs).max() > 0.5 * fz  # a real sweep into saturation, not zeros
    mu_y = tire_model.formula_lateral(0.1, math.sin(camber), fz, p)[1]
    assert abs(mu_y) == pytest.approx(
        abs(p.p_dy1 * (1.0 - p.p_dy3 * math.sin(camber) ** 2)), rel=1e-12)


def test_commonroad_zero_camber_drops_the_shifts():
    tire_model, p = commonroad()
    fz = 3000.0
    assert tire_model.formula_lateral(0.0, 0.0, fz, p)[0] == 0.0
    with_shifts = commonroad_as_mf(p, fz)
    assert abs(lateral_force_and_aligning_moment(with_shifts, 0.0, fz, 1.0)[0]) > 50.0
    no_shift = dataclasses.replace(with_shifts, phy1=0.0, pvy1=0.0)
    alphas = np.radians(np.linspace(-15.0, 15.0, 61))
    ours, _ = sweep(no_shift, alphas, fz, 1.0)
    theirs = np.array([tire_model.formula_lateral(-math.tan(a), 0.0, fz, p)[0] for a in alphas])
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-6 * np.abs(theirs).max())


@pytest.mark.parametrize("fz", [2000.0, 3000.0, 6000.0])
def test_commonroad_cornering_stiffness_is_linear_in_load(fz):
    """Away from Fz0, CommonRoad's K_y = -PKY1 Fz; MF 5.2 bends it with sin(2 atan(.))."""
    tire_model, p = commonroad()
    tire = dataclasses.replace(commonroad_as_mf(p, 4000.0), phy1=0.0, pvy1=0.0)
    h = 1e-6
    theirs = -(tire_model.formula_lateral(h, 0.0, fz, p)[0]
               - tire_model.formula_lateral(-h, 0.0, fz, p)[0]) / (2 * h)
    assert theirs == pytest.approx(-p.p_ky1 * fz, rel=1e-6)
    ratio = cornering_stiffness(tire, fz) / theirs
    assert ratio == pytest.approx(4000.0 / fz * math.sin(2.0 * math.atan(fz / 4000.0)), rel=1e-6)
    assert abs(ratio - 1.0) > 0.02
