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
- roll of the sprung mass ``m_s = m - 2 (m_u,f + m_u,r)`` about the roll axis (a line through
  the front and rear roll centres), states ``phi`` (ISO 8855: about +x, right side down > 0)
  and ``phi'``::

      I_x phi'' = m_s h' (f_y cos phi + g cos(theta) sin phi) - K_phi phi - C_phi phi'

  with ``f_y = sum F_y / m`` the lateral specific force in the road plane, ``h'`` the sprung CG's
  height above the roll axis, ``I_x = I_phi,s + m_s h'^2`` (parallel axes) and ``theta`` the road
  bank. The sprung mass's lateral motion relative to the roll axis (``m_s h' phi''``) is not fed
  back into the lateral and yaw equations (as in the brief's 4-DOF yaw-roll form);
- vertical loads: static share times ``cos(theta)``; longitudinal transfer lagged by a first-order
  time constant (standing in for pitch); lateral transfer per axle ``dFz = share (K_phi phi +
  C_phi phi') / T + (m_s,axle h_rc + m_u,axle h_u) f_y / T`` (elastic + damping part of the roll
  moment split by the front roll-stiffness share, geometric part through the roll centre,
  unsprung part with the unsprung CG at the wheel centre ``h_u = wheel_radius``); the last two
  need ``f_y``, which needs the loads: one fixed-point step resolves that algebraic loop (``f_y``
  from the tire forces at the elastic-only loads, so those two parts carry the load sensitivity of
  the tire pairs: about 1.5 % of them, measured 1.4 % (0.3 % of the whole transfer) in a 4 m/s2 turn with
  8 / 12 cm roll centres, less with CommonRoad's roll axis on the ground); plus,
  at the front wheels, the dynamic tire force of a quarter car per wheel on the road profile;
- road bank ``theta`` (``road_bank_angle``, a roll of the road surface: positive falls to the
  right), constant and always across the vehicle's path (a banked curve or crowned lane that the
  vehicle follows): gravity's in-plane part in the lateral equation ``v' = -u r + f_y - g sin
  theta``, normal loads scaled by ``cos theta``, and the roll equation above;
- longitudinal forces: rolling resistance on every wheel, rear-wheel drive, brakes split
  70/30 front/rear, each limited by ``0.9 mu F_z``; aerodynamic drag.

The IMU
-------
The accelerometer sits on the sprung mass at ``(x_i, y_i, z_i)`` from the CG (body axes,
``imu_position_*``), ``z_b = h_cg + z_i - h_ra(x_i)`` above the roll axis at zero roll. In the
road-plane yaw frame (origin at the zero-roll CG, turning at ``r``), a point fixed in that frame
at ``(x, y)`` accelerates laterally by ``v' + u r + r' x - r^2 y``. The IMU point also rolls with
the body about the roll axis: ``y = y_i cos phi - z_b sin phi``, ``z = y_i sin phi + z_b cos phi``
(+ ``h_ra``), so relative to the frame it accelerates by ``(y'', z'') = phi'' (-(y_i s + z_b c),
y_i c - z_b s) - phi'^2 (y_i c - z_b s, y_i s + z_b c)`` (``c, s = cos, sin phi``; Coriolis acts
along x only). Gravity in that frame is ``(0, -g sin theta, -g cos theta)``. The accelerometer
measures the specific force ``A - g_vec`` along the body's lateral axis ``(0, c, s)``; the
roll-relative terms combine to ``-phi'' z_b - phi'^2 y_i``, and::

    a_y,meas = (v' + u r + r' x_i - r^2 (y_i c - z_b s)) c - phi'' z_b - phi'^2 y_i
               + g sin(phi + theta) + bias + noise

(pitch, heave and the roll axis's inclination are neglected). With ``v' + u r = f_y - g sin theta``
this is ``f_y cos phi + g cos theta sin phi`` plus lever-arm terms; at the CG in a steady turn it
is ``u r cos phi + g sin(phi + theta)``. ``VehicleOutputs.accel_y`` stays ``f_y`` (the CG's
lateral acceleration in the road plane) and ``accel_y_imu`` is the reading without errors.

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
from .params import ParameterError, default_set, quantity, validate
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
    peak_lateral_force,
    relaxation_length,
)

_D = default_set("vehicle")

STATE_NAMES = (
    "u", "v", "r", "x", "y", "yaw", "distance",
    "alpha_fl", "alpha_fr", "alpha_rl", "alpha_rr",
    "accel_x_lagged", "roll_angle", "roll_rate",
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
    """Chassis parameters (default: CommonRoad vehicle 2, see ``data/vehicle_cr2.toml``).

    A lower bound that is not 0 is the smallest physically meaningful value (a 1:10 model car's
    mass and inertia, a track of 5 cm, a load-transfer lag of 1 ms): below it, a value such as a
    denormal 5e-324 gives forces that are not finite at the first step, so it is refused with the
    other parameters instead."""

    mass: float = quantity(_D["mass"], "kg", "vehicle mass", low=1.0, high=1e5)
    yaw_inertia: float = quantity(_D["yaw_inertia"], "kg.m2", "yaw moment of inertia", low=0.01, high=1e6)
    cg_to_front_axle: float = quantity(_D["cg_to_front_axle"], "m", "distance a from CG to front axle", low=0.0, high=10.0, low_open=True)
    cg_to_rear_axle: float = quantity(_D["cg_to_rear_axle"], "m", "distance b from CG to rear axle", low=0.0, high=10.0, low_open=True)
    cg_height: float = quantity(_D["cg_height"], "m", "CG height above ground", low=0.0, high=5.0)
    track_front: float = quantity(_D["track_front"], "m", "front track width", low=0.05, high=5.0)
    track_rear: float = quantity(_D["track_rear"], "m", "rear track width", low=0.05, high=5.0)
    wheel_radius: float = quantity(_D["wheel_radius"], "m", "wheel rolling radius", low=0.0, high=2.0, low_open=True)
    roll_stiffness_front_share: float = quantity(_D["roll_stiffness_front_share"], "1", "front share of total roll stiffness (and of roll damping)", low=0.0, high=1.0)
    roll_stiffness: float = quantity(_D["roll_stiffness"], "N.m/rad", "total roll stiffness K_phi of the suspension (both axles)", low=0.0, high=1e7, low_open=True)
    roll_damping: float = quantity(_D["roll_damping"], "N.m.s/rad", "total roll damping C_phi of the suspension (both axles)", low=0.0, high=1e6)
    roll_inertia: float = quantity(_D["roll_inertia"], "kg.m2", "roll moment of inertia of the sprung mass about its CG", low=0.0, high=1e5, low_open=True)
    roll_centre_height_front: float = quantity(_D["roll_centre_height_front"], "m", "roll-axis (roll-centre) height above ground at the front axle", low=-1.0, high=2.0)
    roll_centre_height_rear: float = quantity(_D["roll_centre_height_rear"], "m", "roll-axis (roll-centre) height above ground at the rear axle", low=-1.0, high=2.0)
    sprung_cg_height: float = quantity(_D["sprung_cg_height"], "m", "sprung-mass CG height above ground", low=0.0, high=5.0)
    load_transfer_time_constant: float = quantity(_D["load_transfer_time_constant"], "s", "lag of the longitudinal load transfer behind acceleration (pitch)", low=1e-3, high=2.0)
    unsprung_mass_front: float = quantity(_D["unsprung_mass_front"], "kg", "unsprung mass per front wheel", low=0.0, high=1000.0, low_open=True)
    unsprung_mass_rear: float = quantity(_D["unsprung_mass_rear"], "kg", "unsprung mass per rear wheel", low=0.0, high=1000.0, low_open=True)
    sprung_mass_front: float = quantity(_D["sprung_mass_front"], "kg", "sprung mass per front corner (quarter car)", low=0.0, high=1e4, low_open=True)
    suspension_stiffness_front: float = quantity(_D["suspension_stiffness_front"], "N/m", "front suspension spring rate per wheel", low=0.0, high=1e7, low_open=True)
    suspension_damping_front: float = quantity(_D["suspension_damping_front"], "N.s/m", "front damper rate per wheel", low=0.0, high=1e6)
    tire_vertical_stiffness: float = quantity(_D["tire_vertical_stiffness"], "N/m", "tire radial stiffness", low=0.0, high=1e8, low_open=True)
    tire_vertical_damping: float = quantity(_D["tire_vertical_damping"], "N.s/m", "tire radial damping", low=0.0, high=1e6)
    rolling_resistance: float = quantity(_D["rolling_resistance"], "1", "rolling resistance coefficient", low=0.0, high=0.2)
    drag_area: float = quantity(_D["drag_area"], "m2", "aerodynamic drag area c_d A", low=0.0, high=20.0)
    air_density: float = quantity(_D["air_density"], "kg/m3", "air density", low=0.0, high=5.0)
    gravity: float = quantity(_D["gravity"], "m/s2", "gravitational acceleration", low=0.0, high=100.0, low_open=True)
    imu_position_x: float = quantity(_D["imu_position_x"], "m", "IMU (lateral accelerometer) position from the CG, forward (body x)", low=-5.0, high=5.0)
    imu_position_y: float = quantity(_D["imu_position_y"], "m", "IMU (lateral accelerometer) position from the CG, left (body y)", low=-2.0, high=2.0)
    imu_position_z: float = quantity(_D["imu_position_z"], "m", "IMU (lateral accelerometer) position from the CG, up (body z)", low=-2.0, high=2.0)

    def __post_init__(self) -> None:
        validate(self)
        if self.sprung_mass <= 0.0:
            raise ParameterError("mass", self.mass, "> 2 (unsprung_mass_front + unsprung_mass_rear) kg")
        if self.roll_stiffness <= self.sprung_mass * self.gravity * self.roll_lever:
            raise ParameterError("roll_stiffness", self.roll_stiffness,
                                 f"> m_s g h' = {self.sprung_mass * self.gravity * self.roll_lever!r} N.m/rad "
                                 "(else the body rolls over under its own weight)")

    @property
    def wheelbase(self) -> float:
        """L = a + b, m."""
        return self.cg_to_front_axle + self.cg_to_rear_axle

    @property
    def sprung_mass(self) -> float:
        """m_s = mass - 2 (unsprung_mass_front + unsprung_mass_rear), kg."""
        return self.mass - 2.0 * (self.unsprung_mass_front + self.unsprung_mass_rear)

    def roll_axis_height(self, x: float = 0.0) -> float:
        """Height of the roll axis above ground at ``x`` m ahead of the CG (linear between the
        front and rear roll centres), m."""
        hf, hr = self.roll_centre_height_front, self.roll_centre_height_rear
        return hr + (hf - hr) * (x + self.cg_to_rear_axle) / self.wheelbase

    @property
    def roll_lever(self) -> float:
        """h': height of the sprung mass's CG above the roll axis, m."""
        return self.sprung_cg_height - self.roll_axis_height()

    @property
    def roll_axis_inertia(self) -> float:
        """I_x = roll_inertia + m_s h'^2: the sprung mass's roll inertia about the roll axis, kg.m2."""
        h = self.roll_lever
        return self.roll_inertia + self.sprung_mass * h * h

    def roll_gradient(self) -> float:
        """Steady roll angle per lateral specific force on a level road, small angles:
        ``m_s h' / (K_phi - m_s g h')``, rad per m/s2 (from the roll equation with phi'' = phi' = 0)."""
        msh = self.sprung_mass * self.roll_lever
        return msh / (self.roll_stiffness - msh * self.gravity)

    def roll_natural_frequency(self) -> float:
        """Undamped roll natural frequency ``sqrt((K_phi - m_s g h') / I_x) / (2 pi)``, Hz."""
        k = self.roll_stiffness - self.sprung_mass * self.gravity * self.roll_lever
        return math.sqrt(k / self.roll_axis_inertia) / (2.0 * math.pi)

    def roll_damping_ratio(self) -> float:
        """``C_phi / (2 sqrt((K_phi - m_s g h') I_x))``."""
        k = self.roll_stiffness - self.sprung_mass * self.gravity * self.roll_lever
        return self.roll_damping / (2.0 * math.sqrt(k * self.roll_axis_inertia))

    def static_axle_loads(self) -> tuple[float, float]:
        """Static front and rear axle loads, N."""
        w = self.mass * self.gravity
        return w * self.cg_to_rear_axle / self.wheelbase, w * self.cg_to_front_axle / self.wheelbase


@dataclass
class VehicleOutputs:
    """Quantities of one model evaluation that the plant reports."""

    accel_x: float = 0.0
    accel_y: float = 0.0
    """Lateral specific force at the CG in the road plane, sum of tire lateral forces / m, m/s2."""
    accel_y_imu: float = 0.0
    """The IMU's noise-free, bias-free lateral reading (body y axis, gravity included), m/s2."""
    front_grip_utilization: float = 0.0
    """|Fy_fl + Fy_fr| / (Dy_fl + Dy_fr), Dy the Magic-Formula peak lateral force at each load."""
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
        bank = road.params.road_bank_angle
        self.bank = bank
        self.cos_bank, self.sin_bank = math.cos(bank), math.sin(bank)
        fzf, fzr = params.static_axle_loads()
        cb = self.cos_bank
        self.fz_static = (0.5 * fzf * cb, 0.5 * fzf * cb, 0.5 * fzr * cb, 0.5 * fzr * cb)
        p = params
        m_s = p.sprung_mass
        self.roll_msh = m_s * p.roll_lever
        """m_s h' of the roll equation, kg.m."""
        self.roll_ix = p.roll_axis_inertia
        h_u = p.wheel_radius  # unsprung masses' CG at the wheel centres
        self.lt_geo_front = (m_s * p.cg_to_rear_axle / p.wheelbase * p.roll_centre_height_front
                             + 2.0 * p.unsprung_mass_front * h_u) / p.track_front
        self.lt_geo_rear = (m_s * p.cg_to_front_axle / p.wheelbase * p.roll_centre_height_rear
                            + 2.0 * p.unsprung_mass_rear * h_u) / p.track_rear
        """Geometric (roll-centre) plus unsprung lateral load transfer per axle, N per m/s2 of f_y."""
        self.imu_z_axis = p.cg_height + p.imu_position_z - p.roll_axis_height(p.imu_position_x)
        """Height of the IMU above the roll axis (at zero roll), m."""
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
            p.roll_stiffness, p.roll_damping, self.roll_ix, self.roll_msh, self.lt_geo_front,
            self.lt_geo_rear, p.gravity, self.cos_bank, self.sin_bank, self.bank,
            p.imu_position_x, p.imu_position_y, self.imu_z_axis,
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
        # longitudinal transfer lagged (pitch); lateral from the roll moment of the suspension
        # (split by the front share) plus the geometric and unsprung parts, which need f_y: one
        # fixed-point step, f_y estimated from the tire forces at the elastic-only loads
        axl, phi, phid = x[11], x[12], x[13]
        dlong = 0.5 * m * axl * h / L
        share = p.roll_stiffness_front_share
        roll_moment = p.roll_stiffness * phi + p.roll_damping * phid
        el_f = share * roll_moment / p.track_front
        el_r = (1.0 - share) * roll_moment / p.track_rear
        fs = self.fz_static
        # front quarter cars: dynamic tire force on the road's profile
        zl, zr, sl, sr = self.road.elevation_and_slope(s + a)
        kt, ct = p.tire_vertical_stiffness, p.tire_vertical_damping
        tire_l = kt * (zl - x[16]) + ct * (sl * u - x[17])
        tire_r = kt * (zr - x[20]) + ct * (sr * u - x[21])
        tire = self.tire
        cd, sd = math.cos(delta), math.sin(delta)
        fz_fl, fz_fr, fz_rl, fz_rr, _, _ = _wheel_loads(fs, dlong, el_f, el_r, tire_l, tire_r)
        fy_est = (
            (lateral_force_and_aligning_moment(tire, x[7], fz_fl, mu)[0]
             - lateral_force_and_aligning_moment(tire, -x[8], fz_fr, mu)[0]) * cd
            + lateral_force_and_aligning_moment(tire, x[9], fz_rl, mu)[0]
            - lateral_force_and_aligning_moment(tire, -x[10], fz_rr, mu)[0]
        ) / m
        dlat_f = el_f + self.lt_geo_front * fy_est
        dlat_r = el_r + self.lt_geo_rear * fy_est
        fz_fl, fz_fr, fz_rl, fz_rr, dyn_fl, dyn_fr = _wheel_loads(fs, dlong, dlat_f, dlat_r, tire_l, tire_r)

        # --- wheel kinematics and relaxed slip angles ------------------------------------
        vx_fl, vx_fr = u - r * hf, u + r * hf
        vx_rl, vx_rr = u - r * hr, u + r * hr
        vy_f, vy_r = v + r * a, v - r * b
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
        susp_l = ks * (x[14] - x[16]) + cs * (x[15] - x[17])
        susp_r = ks * (x[18] - x[20]) + cs * (x[19] - x[21])

        # --- roll of the sprung mass about the roll axis ----------------------------------
        g, cb, sb = p.gravity, self.cos_bank, self.sin_bank
        c_phi, s_phi = math.cos(phi), math.sin(phi)
        phidd = (self.roll_msh * (ay * c_phi + g * cb * s_phi) - roll_moment) / self.roll_ix
        v_dot = -u * r + ay - g * sb
        r_dot = yaw_moment / p.yaw_inertia

        cy, sy = math.cos(yaw), math.sin(yaw)
        dx = [
            v * r + ax,
            v_dot,
            r_dot,
            u * cy - v * sy,
            u * sy + v * cy,
            r,
            u,
            d_al_fl, d_al_fr, d_al_rl, d_al_rr,
            (ax - axl) / tau,
            phid,
            phidd,
            x[15], -susp_l / ms, x[17], (susp_l + dyn_fl) / mu_,
            x[19], -susp_r / ms, x[21], (susp_r + dyn_fr) / mu_,
        ]  # fmt: skip

        if out is not None:
            # the IMU on the sprung mass (derivation: the module docstring, "The IMU")
            y_b, z_b = p.imu_position_y, self.imu_z_axis
            a_imu = ((v_dot + u * r + r_dot * p.imu_position_x - r * r * (y_b * c_phi - z_b * s_phi)) * c_phi
                     - phidd * z_b - phid * phid * y_b + g * math.sin(phi + self.bank))
            self._fill_outputs(out, delta, (ax, ay, fz_fl, fz_fr, fz_rl, fz_rr, fy_fl, fy_fr, fy_rl,
                                            fy_rr, mz_fl, mz_fr, mz_rl, mz_rr, fx_fl, fx_fr, a_imu))
        return dx

    def _fill_outputs(self, out: VehicleOutputs, delta: float, forces) -> None:
        """``out`` from ``(ax, ay, fz x4, fy x4, mz x4, fx_fl, fx_fr, a_imu)`` and the steering geometry."""
        (ax, ay, fz_fl, fz_fr, fz_rl, fz_rr, fy_fl, fy_fr, fy_rl, fy_rr,
         mz_fl, mz_fr, mz_rl, mz_rr, fx_fl, fx_fr, a_imu) = forces
        m_kp = resisting_kingpin_moment(
            self.kingpin, delta, fy_fl, fy_fr, mz_fl, mz_fr, fx_fl, fx_fr, fz_fl, fz_fr
        )
        f_rack = rack_force_from_moment(self.linkage, m_kp)
        out.accel_x, out.accel_y, out.accel_y_imu = ax, ay, a_imu
        peak = peak_lateral_force(self.tire, fz_fl, self.mu) + peak_lateral_force(self.tire, fz_fr, self.mu)
        out.front_grip_utilization = abs(fy_fl + fy_fr) / peak if peak > 0.0 else 0.0
        out.fz = (fz_fl, fz_fr, fz_rl, fz_rr)
        out.fy = (fy_fl, fy_fr, fy_rl, fy_rr)
        out.mz = (mz_fl, mz_fr, mz_rl, mz_rr)
        out.kingpin_moment = m_kp
        out.rack_force = f_rack
        out.feedback_torque = feedback_torque(self.linkage, f_rack)


def _wheel_loads(fs, dlong: float, dlat_f: float, dlat_r: float, tire_l: float, tire_r: float):
    """Wheel loads (fl, fr, rl, rr, N) and the front tires' dynamic forces from the static loads
    ``fs``, the longitudinal and per-axle lateral transfers and the front tires' spring-damper
    forces on the road (each limited so that no load is negative)."""
    qs_fl = fs[0] - dlong - dlat_f
    qs_fr = fs[1] - dlong + dlat_f
    dyn_fl = max(tire_l, -qs_fl)
    dyn_fr = max(tire_r, -qs_fr)
    return (max(qs_fl + dyn_fl, 0.0), max(qs_fr + dyn_fr, 0.0), max(fs[2] + dlong - dlat_r, 0.0),
            max(fs[3] + dlong + dlat_r, 0.0), dyn_fl, dyn_fr)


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
