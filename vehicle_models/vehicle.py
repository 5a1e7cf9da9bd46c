"""Planar vehicle dynamics with four Magic-Formula tires and front quarter cars.

The state is a flat list of floats (scalar arithmetic is faster than small numpy arrays
at one call per sub-step); :data:`STATE_NAMES` gives the meaning of each entry.

Model (ISO 8855, body axes at the centre of gravity):

- planar rigid body: longitudinal speed ``u``, lateral speed ``v``, yaw rate ``r``, ground
  pose ``(X, Y, psi)`` and distance travelled ``s``;
- four tires, each with its own slip angle from the wheel-centre velocity (track widths
  included), first-order lateral relaxation ``d alpha'/dt = |v_x| / sigma (alpha - alpha')``
  and Magic Formula pure-slip ``F_y``, ``M_z`` at its own vertical load (parallel steer on
  the front axle; no combined slip: longitudinal forces are small in these manoeuvres);
  right-side tires mirror the left-side tire of the file, so its offsets cancel pairwise;
- vertical loads: static share, longitudinal and lateral load transfer (lateral split by
  the front roll-stiffness share, both lagged by a first-order time constant that stands
  in for roll and pitch dynamics), plus, at the front wheels, the dynamic tire force of a
  quarter car per wheel driven by the road profile of its track;
- longitudinal forces: rolling resistance on every wheel, rear-wheel drive, brakes split
  70/30 front/rear, each limited by ``0.9 mu F_z``; aerodynamic drag.

The steering feedback torque truth follows from the front-wheel forces through
:mod:`vehicle_models.steering`.

Two implementations of the same equations
------------------------------------------
:meth:`VehicleModel.derivatives_python` is the model as written here, the reference.
``vehicle_models/_kernels.c`` is the same right-hand side and RK4 step compiled,
expression for expression, so that its results are bit-identical to the Python (on IEEE
doubles with the same libm; ``tests/test_vehicle_kernel.py`` checks it). :meth:`VehicleModel.derivatives`
and :meth:`VehicleModel.integrate` use the compiled kernel when it is importable (it is built
when the project is installed, and bundled into VehiclePlant.fmu) and the Python otherwise;
``SBW_KERNELS=python`` in the environment forces the Python (see :mod:`vehicle_models.kernels`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .kernels import compiled
from .params import default_set, quantity, validate
from .road import RoadProfile
from .steering import (
    KingpinGeometry,
    SteeringLinkage,
    feedback_torque,
    rack_force_from_moment,
    resisting_kingpin_moment,
)
from .tire import (
    _EPS_FORCE,
    _EPS_STIFF,
    _TWO_OVER_PI,
    MagicFormulaTire,
    lateral_force_and_aligning_moment,
    relaxation_length,
)

_D = default_set("vehicle")

STATE_NAMES = (
    "u", "v", "r", "x", "y", "yaw", "distance",
    "alpha_fl", "alpha_fr", "alpha_rl", "alpha_rr",
    "accel_x_lagged", "accel_y_lagged",
    "zs_fl", "zs_fl_dot", "zu_fl", "zu_fl_dot",
    "zs_fr", "zs_fr_dot", "zu_fr", "zu_fr_dot",
)  # fmt: skip
N_STATES = len(STATE_NAMES)

MIN_SLIP_SPEED = 1.0
"""m/s: wheel speed below which slip angles use this value in the denominator."""
MIN_RELAXATION_LENGTH = 0.05
"""m: lower bound of the relaxation length (an unloaded tire)."""
BRAKE_SHARE_FRONT = 0.7


@dataclass(frozen=True)
class VehicleParameters:
    """Chassis parameters (default: CommonRoad vehicle 2, see ``data/vehicle_cr2.toml``)."""

    mass: float = quantity(_D["mass"], "kg", "vehicle mass", low=0.0, high=1e5, low_open=True)
    yaw_inertia: float = quantity(_D["yaw_inertia"], "kg.m2", "yaw moment of inertia", low=0.0, high=1e6, low_open=True)
    cg_to_front_axle: float = quantity(_D["cg_to_front_axle"], "m", "distance a from CG to front axle", low=0.0, high=10.0, low_open=True)
    cg_to_rear_axle: float = quantity(_D["cg_to_rear_axle"], "m", "distance b from CG to rear axle", low=0.0, high=10.0, low_open=True)
    cg_height: float = quantity(_D["cg_height"], "m", "CG height above ground", low=0.0, high=5.0)
    track_front: float = quantity(_D["track_front"], "m", "front track width", low=0.0, high=5.0, low_open=True)
    track_rear: float = quantity(_D["track_rear"], "m", "rear track width", low=0.0, high=5.0, low_open=True)
    wheel_radius: float = quantity(_D["wheel_radius"], "m", "wheel rolling radius", low=0.0, high=2.0, low_open=True)
    roll_stiffness_front_share: float = quantity(_D["roll_stiffness_front_share"], "1", "front share of total roll stiffness", low=0.0, high=1.0)
    load_transfer_time_constant: float = quantity(_D["load_transfer_time_constant"], "s", "lag of load transfer behind acceleration", low=0.0, high=2.0, low_open=True)
    unsprung_mass_front: float = quantity(_D["unsprung_mass_front"], "kg", "unsprung mass per front wheel", low=0.0, high=1000.0, low_open=True)
    sprung_mass_front: float = quantity(_D["sprung_mass_front"], "kg", "sprung mass per front corner (quarter car)", low=0.0, high=1e4, low_open=True)
    suspension_stiffness_front: float = quantity(_D["suspension_stiffness_front"], "N/m", "front suspension spring rate per wheel", low=0.0, high=1e7, low_open=True)
    suspension_damping_front: float = quantity(_D["suspension_damping_front"], "N.s/m", "front damper rate per wheel", low=0.0, high=1e6)
    tire_vertical_stiffness: float = quantity(_D["tire_vertical_stiffness"], "N/m", "tire radial stiffness", low=0.0, high=1e8, low_open=True)
    tire_vertical_damping: float = quantity(_D["tire_vertical_damping"], "N.s/m", "tire radial damping", low=0.0, high=1e6)
    rolling_resistance: float = quantity(_D["rolling_resistance"], "1", "rolling resistance coefficient", low=0.0, high=0.2)
    drag_area: float = quantity(_D["drag_area"], "m2", "aerodynamic drag area c_d A", low=0.0, high=20.0)
    air_density: float = quantity(_D["air_density"], "kg/m3", "air density", low=0.0, high=5.0)
    gravity: float = quantity(_D["gravity"], "m/s2", "gravitational acceleration", low=0.0, high=100.0, low_open=True)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def wheelbase(self) -> float:
        """L = a + b, m."""
        return self.cg_to_front_axle + self.cg_to_rear_axle

    def static_axle_loads(self) -> tuple[float, float]:
        """Static front and rear axle loads, N."""
        w = self.mass * self.gravity
        return w * self.cg_to_rear_axle / self.wheelbase, w * self.cg_to_front_axle / self.wheelbase


@dataclass
class VehicleOutputs:
    """Quantities of one model evaluation that the plant reports."""

    accel_x: float = 0.0
    accel_y: float = 0.0
    fz: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    fy: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    mz: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    kingpin_moment: float = 0.0
    rack_force: float = 0.0
    feedback_torque: float = 0.0


class VehicleModel:
    """The vehicle's equations, bound to one parameter set, tire, road and friction.

    Parameters
    ----------
    params, linkage, kingpin, tire, road
        Chassis, steering linkage, kingpin geometry, tire coefficients and road profile.
    mu
        Road friction coefficient relative to the tire's test surface.

    The compiled kernel copies the parameters, tire, road tables and ``mu`` when the model is
    built: to change one, build a new model (reassigning an attribute would reach the Python
    equations only).
    """

    def __init__(
        self,
        params: VehicleParameters,
        linkage: SteeringLinkage,
        kingpin: KingpinGeometry,
        tire: MagicFormulaTire,
        road: RoadProfile,
        mu: float,
    ) -> None:
        self.p = params
        self.linkage = linkage
        self.kingpin = kingpin
        self.tire = tire
        self.road = road
        self.mu = mu
        fzf, fzr = params.static_axle_loads()
        self.fz_static = (0.5 * fzf, 0.5 * fzf, 0.5 * fzr, 0.5 * fzr)
        kernels = compiled()
        self.kernel = None if kernels is None else self._make_kernel(kernels.Kernel)
        """The compiled equations (``None``: the Python ones)."""

    @property
    def backend(self) -> str:
        """``"c"`` (the compiled kernel) or ``"python"``."""
        return "python" if self.kernel is None else "c"

    def _make_kernel(self, kernel_type):
        p, t = self.p, self.tire
        chassis = (
            p.cg_to_front_axle, p.cg_to_rear_axle, p.cg_height, p.track_front, p.track_rear,
            p.mass, p.roll_stiffness_front_share, p.tire_vertical_stiffness,
            p.tire_vertical_damping, p.suspension_stiffness_front, p.suspension_damping_front,
            p.sprung_mass_front, p.unsprung_mass_front, p.rolling_resistance, p.air_density,
            p.drag_area, p.yaw_inertia, p.load_transfer_time_constant,
        )  # fmt: skip
        constants = (MIN_SLIP_SPEED, MIN_RELAXATION_LENGTH, BRAKE_SHARE_FRONT, _EPS_FORCE,
                     _EPS_STIFF, _TWO_OVER_PI)
        return kernel_type(chassis, t._k, (t.pty1, t.pty2, t.unloaded_radius, t.lfzo),
                       self.fz_static, self.mu, self.road.tables(), constants)

    def initial_state(self, speed: float) -> list[float]:
        """Straight-ahead equilibrium at ``speed`` m/s on the road's level."""
        x = [0.0] * N_STATES
        x[0] = speed
        return x

    def derivatives(
        self, x: list[float], delta: float, accel_cmd: float, out: VehicleOutputs | None = None
    ) -> list[float]:
        """Right-hand side ``dx/dt`` at state ``x`` with road-wheel angle ``delta`` (rad) and
        longitudinal acceleration demand ``accel_cmd`` (m/s2); fills ``out`` if given.

        The compiled kernel's when there is one, else :meth:`derivatives_python` (same bits)."""
        kernel = self.kernel
        if kernel is None:
            return self.derivatives_python(x, delta, accel_cmd, out)
        if out is None:
            return kernel.derivatives(x, delta, accel_cmd)
        dx, forces = kernel.derivatives_out(x, delta, accel_cmd)
        self._fill_outputs(out, delta, forces)
        return dx

    def integrate(self, x: list[float], h: float, n: int, delta: float, accel_cmd: float) -> list[float]:
        """The state after ``n`` :func:`rk4_step` of size ``h`` s with ``delta`` and
        ``accel_cmd`` held (the compiled kernel's when there is one)."""
        kernel = self.kernel
        if kernel is not None:
            return kernel.integrate(x, h, n, delta, accel_cmd)
        f = self.derivatives_python
        for _ in range(n):
            x = rk4_step(f, x, h, delta, accel_cmd)
        return x

    def advance(self, x: list[float], h: float, n: int, delta: float, accel_cmd: float,
                out: VehicleOutputs) -> list[float]:
        """:meth:`integrate`, then ``out`` filled by :meth:`derivatives` at the new state (one
        call of the compiled kernel when there is one); returns the new state."""
        kernel = self.kernel
        if kernel is None:
            x = self.integrate(x, h, n, delta, accel_cmd)
            self.derivatives_python(x, delta, accel_cmd, out)
            return x
        x, forces = kernel.advance(x, h, n, delta, accel_cmd)
        self._fill_outputs(out, delta, forces)
        return x

    def derivatives_python(
        self, x: list[float], delta: float, accel_cmd: float, out: VehicleOutputs | None = None
    ) -> list[float]:
        """:meth:`derivatives` in Python: the reference the compiled kernel is checked against."""
        p, mu = self.p, self.mu
        u, v, r, _, _, yaw, s = x[0], x[1], x[2], x[3], x[4], x[5], x[6]
        a, b = p.cg_to_front_axle, p.cg_to_rear_axle
        L, h = a + b, p.cg_height
        hf, hr = 0.5 * p.track_front, 0.5 * p.track_rear
        m = p.mass

        # --- vertical loads -------------------------------------------------------------
        axl, ayl = x[11], x[12]
        dlong = 0.5 * m * axl * h / L
        dlat_f = m * ayl * h * p.roll_stiffness_front_share / p.track_front
        dlat_r = m * ayl * h * (1.0 - p.roll_stiffness_front_share) / p.track_rear
        fs = self.fz_static
        # front quarter cars: dynamic tire force on the road's profile
        zl, zr, sl, sr = self.road.elevation_and_slope(s + a)
        kt, ct = p.tire_vertical_stiffness, p.tire_vertical_damping
        qs_fl = fs[0] - dlong - dlat_f
        qs_fr = fs[1] - dlong + dlat_f
        dyn_fl = max(kt * (zl - x[15]) + ct * (sl * u - x[16]), -qs_fl)
        dyn_fr = max(kt * (zr - x[19]) + ct * (sr * u - x[20]), -qs_fr)
        fz_fl = max(qs_fl + dyn_fl, 0.0)
        fz_fr = max(qs_fr + dyn_fr, 0.0)
        fz_rl = max(fs[2] + dlong - dlat_r, 0.0)
        fz_rr = max(fs[3] + dlong + dlat_r, 0.0)

        # --- wheel kinematics and relaxed slip angles ------------------------------------
        vx_fl, vx_fr = u - r * hf, u + r * hf
        vx_rl, vx_rr = u - r * hr, u + r * hr
        vy_f, vy_r = v + r * a, v - r * b
        tire = self.tire
        alpha_fl = delta - math.atan(vy_f / max(vx_fl, MIN_SLIP_SPEED))
        alpha_fr = delta - math.atan(vy_f / max(vx_fr, MIN_SLIP_SPEED))
        alpha_rl = -math.atan(vy_r / max(vx_rl, MIN_SLIP_SPEED))
        alpha_rr = -math.atan(vy_r / max(vx_rr, MIN_SLIP_SPEED))
        sig = MIN_RELAXATION_LENGTH
        d_al_fl = abs(vx_fl) / max(relaxation_length(tire, fz_fl), sig) * (alpha_fl - x[7])
        d_al_fr = abs(vx_fr) / max(relaxation_length(tire, fz_fr), sig) * (alpha_fr - x[8])
        d_al_rl = abs(vx_rl) / max(relaxation_length(tire, fz_rl), sig) * (alpha_rl - x[9])
        d_al_rr = abs(vx_rr) / max(relaxation_length(tire, fz_rr), sig) * (alpha_rr - x[10])

        # the tire file describes a left-side tire; right-side tires are its mirror image
        # (as MF-Tyre's TYRESIDE does), so conicity and ply-steer offsets cancel pairwise
        fy_fl, mz_fl = lateral_force_and_aligning_moment(tire, x[7], fz_fl, mu)
        fy_fr, mz_fr = lateral_force_and_aligning_moment(tire, -x[8], fz_fr, mu)
        fy_rl, mz_rl = lateral_force_and_aligning_moment(tire, x[9], fz_rl, mu)
        fy_rr, mz_rr = lateral_force_and_aligning_moment(tire, -x[10], fz_rr, mu)
        fy_fr, mz_fr, fy_rr, mz_rr = -fy_fr, -mz_fr, -fy_rr, -mz_rr

        # --- longitudinal forces ----------------------------------------------------------
        sgn = 1.0 if u >= 0.0 else -1.0
        crr = p.rolling_resistance
        lim = 0.9 * mu
        if accel_cmd >= 0.0:
            drive_r = 0.5 * m * accel_cmd
            brake_f = 0.0
        else:
            drive_r = 0.5 * m * accel_cmd * (1.0 - BRAKE_SHARE_FRONT)
            brake_f = 0.5 * m * accel_cmd * BRAKE_SHARE_FRONT
        fx_fl = _clamp(brake_f, lim * fz_fl) - sgn * crr * fz_fl
        fx_fr = _clamp(brake_f, lim * fz_fr) - sgn * crr * fz_fr
        fx_rl = _clamp(drive_r, lim * fz_rl) - sgn * crr * fz_rl
        fx_rr = _clamp(drive_r, lim * fz_rr) - sgn * crr * fz_rr

        # --- rigid body ------------------------------------------------------------------
        cd, sd = math.cos(delta), math.sin(delta)
        fxb_fl, fyb_fl = fx_fl * cd - fy_fl * sd, fx_fl * sd + fy_fl * cd
        fxb_fr, fyb_fr = fx_fr * cd - fy_fr * sd, fx_fr * sd + fy_fr * cd
        drag = 0.5 * p.air_density * p.drag_area * u * abs(u)
        sum_fx = fxb_fl + fxb_fr + fx_rl + fx_rr - drag
        sum_fy = fyb_fl + fyb_fr + fy_rl + fy_rr
        yaw_moment = (
            a * (fyb_fl + fyb_fr)
            - b * (fy_rl + fy_rr)
            - hf * (fxb_fl - fxb_fr)
            - hr * (fx_rl - fx_rr)
            + mz_fl + mz_fr + mz_rl + mz_rr
        )
        ax, ay = sum_fx / m, sum_fy / m
        tau = p.load_transfer_time_constant

        # --- quarter cars (displacements from static equilibrium) ------------------------
        ks, cs = p.suspension_stiffness_front, p.suspension_damping_front
        ms, mu_ = p.sprung_mass_front, p.unsprung_mass_front
        susp_l = ks * (x[13] - x[15]) + cs * (x[14] - x[16])
        susp_r = ks * (x[17] - x[19]) + cs * (x[18] - x[20])

        cy, sy = math.cos(yaw), math.sin(yaw)
        dx = [
            v * r + ax,
            -u * r + ay,
            yaw_moment / p.yaw_inertia,
            u * cy - v * sy,
            u * sy + v * cy,
            r,
            u,
            d_al_fl, d_al_fr, d_al_rl, d_al_rr,
            (ax - axl) / tau,
            (ay - ayl) / tau,
            x[14], -susp_l / ms, x[16], (susp_l + dyn_fl) / mu_,
            x[18], -susp_r / ms, x[20], (susp_r + dyn_fr) / mu_,
        ]  # fmt: skip

        if out is not None:
            self._fill_outputs(out, delta, (ax, ay, fz_fl, fz_fr, fz_rl, fz_rr, fy_fl, fy_fr, fy_rl,
                                            fy_rr, mz_fl, mz_fr, mz_rl, mz_rr, fx_fl, fx_fr))
        return dx

    def _fill_outputs(self, out: VehicleOutputs, delta: float, forces) -> None:
        """``out`` from ``(ax, ay, fz x4, fy x4, mz x4, fx_fl, fx_fr)`` and the steering geometry."""
        (ax, ay, fz_fl, fz_fr, fz_rl, fz_rr, fy_fl, fy_fr, fy_rl, fy_rr,
         mz_fl, mz_fr, mz_rl, mz_rr, fx_fl, fx_fr) = forces
        m_kp = resisting_kingpin_moment(
            self.kingpin, delta, fy_fl, fy_fr, mz_fl, mz_fr, fx_fl, fx_fr, fz_fl, fz_fr
        )
        f_rack = rack_force_from_moment(self.linkage, m_kp)
        out.accel_x, out.accel_y = ax, ay
        out.fz = (fz_fl, fz_fr, fz_rl, fz_rr)
        out.fy = (fy_fl, fy_fr, fy_rl, fy_rr)
        out.mz = (mz_fl, mz_fr, mz_rl, mz_rr)
        out.kingpin_moment = m_kp
        out.rack_force = f_rack
        out.feedback_torque = feedback_torque(self.linkage, f_rack)


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def rk4_step(f, x: list[float], h: float, *args) -> list[float]:
    """One classical Runge-Kutta step of ``dx/dt = f(x, *args)`` with step ``h``."""
    k1 = f(x, *args)
    x2 = [xi + 0.5 * h * ki for xi, ki in zip(x, k1, strict=True)]
    k2 = f(x2, *args)
    x3 = [xi + 0.5 * h * ki for xi, ki in zip(x, k2, strict=True)]
    k3 = f(x3, *args)
    x4 = [xi + h * ki for xi, ki in zip(x, k3, strict=True)]
    k4 = f(x4, *args)
    h6 = h / 6.0
    return [xi + h6 * (a + 2.0 * b + 2.0 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)]
