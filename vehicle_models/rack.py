"""The steer-by-wire steering machine: rack, motor, friction, position control, current sensor.

Rack dynamics (paper Eq. 6 with the true, noise-free current):

    M X'' = G T_m - F_f(X') - F_rack,    T_m = K I + T_cog sin(n_cog G X)

with the equivalent mass ``M = m_rack + J_m G^2 + 2 J_w / l_arm^2`` (rack, motor rotor and
both wheels about their kingpins, reflected to the rack), friction

    F_f(v) = (F_c + (F_s - F_c) exp(-(v / v_s)^2)) tanh(v / v_eps) + c v

(Coulomb, Stribeck and viscous, with the sign function regularised), a PID position
controller on the rack (reference ``X_ref = l_arm theta / i_s`` from the handwheel angle,
derivative on the rack velocity, integrator clamped while the current saturates) whose
force demand becomes a current command ``I_cmd = F_cmd / (G K)``, and a closed current
loop of first order. It integrates with a semi-implicit Euler step of
``rack_solver_step``; the controller runs at the same rate.

The current sensor adds white noise, a Gauss-Markov component, commutation ripple at six
times the electrical frequency (amplitude proportional to |I|), an offset and ADC
quantisation: the paper's point is that the current noise is not white.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kernels import compiled
from .params import default_set, quantity, validate
from .sensors import GaussMarkov, NormalDraws, quantize
from .steering import SteeringLinkage

_D = default_set("rack")
_S = default_set("current_sensor")


@dataclass(frozen=True)
class RackParameters:
    """Mechanics and position control of the rack actuator."""

    rack_mass: float = quantity(_D["rack_mass"], "kg", "rack, tie rods and ball-nut mass", low=0.0, high=1e3, low_open=True)
    wheel_steer_inertia: float = quantity(_D["wheel_steer_inertia"], "kg.m2", "steer inertia of one front wheel about its kingpin", low=0.0, high=100.0)
    motor_inertia: float = quantity(_D["motor_inertia"], "kg.m2", "motor rotor inertia", low=0.0, high=1.0)
    motor_to_rack_ratio: float = quantity(_D["motor_to_rack_ratio"], "rad/m", "G: motor angle per rack displacement", low=0.0, high=1e6, low_open=True)
    motor_torque_constant: float = quantity(_D["motor_torque_constant"], "N.m/A", "K: motor torque per current", low=0.0, high=10.0, low_open=True)
    motor_pole_pairs: int = quantity(_D["motor_pole_pairs"], "1", "motor pole pairs", low=1, high=50)
    current_loop_time_constant: float = quantity(_D["current_loop_time_constant"], "s", "time constant of the closed current loop", low=0.0, high=0.1, low_open=True)
    max_current: float = quantity(_D["max_current"], "A", "current limit", low=0.0, high=1e4, low_open=True)
    coulomb_friction: float = quantity(_D["coulomb_friction"], "N", "Coulomb friction force", low=0.0, high=1e5)
    static_friction: float = quantity(_D["static_friction"], "N", "breakaway (Stribeck) friction force", low=0.0, high=1e5)
    stribeck_velocity: float = quantity(_D["stribeck_velocity"], "m/s", "Stribeck velocity", low=0.0, high=1.0, low_open=True)
    viscous_friction: float = quantity(_D["viscous_friction"], "N.s/m", "viscous friction coefficient", low=0.0, high=1e6)
    friction_smoothing_velocity: float = quantity(_D["friction_smoothing_velocity"], "m/s", "velocity of the tanh regularisation of friction", low=0.0, high=1.0, low_open=True)
    cogging_torque: float = quantity(_D["cogging_torque"], "N.m", "amplitude of motor cogging torque", low=0.0, high=10.0)
    cogging_periods: int = quantity(_D["cogging_periods"], "1", "cogging periods per motor revolution", low=0, high=1000)
    position_kp: float = quantity(_D["position_kp"], "N/m", "position controller proportional gain", low=0.0, high=1e9)
    position_ki: float = quantity(_D["position_ki"], "N/(m.s)", "position controller integral gain", low=0.0, high=1e11)
    position_kd: float = quantity(_D["position_kd"], "N.s/m", "position controller derivative gain (on rack velocity)", low=0.0, high=1e8)
    rack_solver_step: float = quantity(_D["rack_solver_step"], "s", "internal integration and control step", low=1e-6, high=1e-2)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class CurrentSensorParameters:
    """Motor-current and rack-position measurement."""

    current_noise: float = quantity(_S["current_noise"], "A", "white current noise (std per sample)", low=0.0, high=100.0)
    current_colored_noise: float = quantity(_S["current_colored_noise"], "A", "std of the Gauss-Markov current noise", low=0.0, high=100.0)
    current_colored_time_constant: float = quantity(_S["current_colored_time_constant"], "s", "correlation time of the Gauss-Markov current noise", low=0.0, high=10.0, low_open=True)
    commutation_ripple: float = quantity(_S["commutation_ripple"], "1", "commutation ripple amplitude per |I|", low=0.0, high=1.0)
    current_offset: float = quantity(_S["current_offset"], "A", "current sensor offset", low=-100.0, high=100.0)
    current_resolution: float = quantity(_S["current_resolution"], "A", "ADC resolution of the current (0: none)", low=0.0, high=10.0)
    rack_position_resolution: float = quantity(_S["rack_position_resolution"], "m", "resolution of the rack position (0: none)", low=0.0, high=0.01)
    noise_seed: int = quantity(0, "1", "seed of the current and position sensor noise", low=0, high=2**63 - 1)

    def __post_init__(self) -> None:
        validate(self)


def equivalent_mass(rp: RackParameters, g: SteeringLinkage) -> float:
    """``M = m_rack + J_m G^2 + 2 J_w / l_arm^2``, kg."""
    G = rp.motor_to_rack_ratio
    return rp.rack_mass + rp.motor_inertia * G * G + 2.0 * rp.wheel_steer_inertia / g.steering_arm**2


def friction_force(rp: RackParameters, velocity: float) -> float:
    """Rack friction ``F_f(v)``, N, opposing positive ``velocity`` (m/s) when positive."""
    fc, fs = rp.coulomb_friction, rp.static_friction
    vs = rp.stribeck_velocity
    level = fc + (fs - fc) * math.exp(-((velocity / vs) ** 2))
    return level * math.tanh(velocity / rp.friction_smoothing_velocity) + rp.viscous_friction * velocity


class RackActuator:
    """State and stepping of the rack actuator.

    Parameters
    ----------
    rack, sensor, steering
        Parameter sets (frozen; the compiled integration takes its constants from them once).
    """

    def __init__(self, rack: RackParameters, sensor: CurrentSensorParameters, steering: SteeringLinkage) -> None:
        self.rp, self.sp, self.g = rack, sensor, steering
        self.mass = equivalent_mass(rack, steering)
        self.gk = rack.motor_to_rack_ratio * rack.motor_torque_constant
        self.current_gain = 1.0 - math.exp(-rack.rack_solver_step / rack.current_loop_time_constant)
        kernels = compiled()
        self.compiled_advance = None if kernels is None else kernels.rack_advance
        """The compiled integration (``None``: the Python one, :meth:`advance_python`)."""
        self.kernel_constants = (
            rack.motor_to_rack_ratio, rack.motor_torque_constant, rack.position_kp, rack.position_ki,
            rack.position_kd, rack.max_current, self.gk, self.current_gain, rack.cogging_torque,
            float(rack.cogging_periods), 1.0 / self.mass, rack.coulomb_friction, rack.static_friction,
            rack.stribeck_velocity, rack.friction_smoothing_velocity, rack.viscous_friction, 0.0,
        )  # fmt: skip
        self.noise = NormalDraws(np.random.default_rng(sensor.noise_seed))
        self.colored = None  # built at the first measurement, when the sample period is known
        self.position = 0.0
        self.velocity = 0.0
        self.current = 0.0
        self.integral = 0.0

    def reference(self, handwheel_angle: float) -> float:
        """Rack position demand ``l_arm theta / i_s``, m."""
        return self.g.steering_arm * handwheel_angle / self.g.steering_ratio

    def advance(self, handwheel_angle: float, rack_force: float, duration: float) -> None:
        """Integrate over ``duration`` s with inputs held constant (compiled when available:
        the same bits as :meth:`advance_python`)."""
        advance = self.compiled_advance
        if advance is None:
            self.advance_python(handwheel_angle, rack_force, duration)
            return
        n = max(1, round(duration / self.rp.rack_solver_step))
        self.position, self.velocity, self.current, self.integral = advance(
            self.kernel_constants, (self.position, self.velocity, self.current, self.integral),
            self.reference(handwheel_angle), rack_force, duration / n, n)

    def advance_python(self, handwheel_angle: float, rack_force: float, duration: float) -> None:
        """:meth:`advance` in Python: the reference the compiled loop is checked against."""
        rp = self.rp
        n = max(1, round(duration / rp.rack_solver_step))
        h = duration / n
        x_ref = self.reference(handwheel_angle)
        G, K = rp.motor_to_rack_ratio, rp.motor_torque_constant
        kp, ki, kd = rp.position_kp, rp.position_ki, rp.position_kd
        i_max, gk, cg = rp.max_current, self.gk, self.current_gain
        t_cog, n_cog = rp.cogging_torque, rp.cogging_periods
        inv_m = 1.0 / self.mass
        x, xd, cur, integ = self.position, self.velocity, self.current, self.integral
        for _ in range(n):
            err = x_ref - x
            f_cmd = kp * err + ki * integ - kd * xd
            i_cmd = f_cmd / gk
            if -i_max < i_cmd < i_max:
                integ += err * h
            else:
                i_cmd = i_max if i_cmd > 0.0 else -i_max
            cur += (i_cmd - cur) * cg
            torque = K * cur + t_cog * math.sin(n_cog * G * x)
            acc = (G * torque - friction_force(rp, xd) - rack_force) * inv_m
            xd += acc * h
            x += xd * h
        self.position, self.velocity, self.current, self.integral = x, xd, cur, integ

    @property
    def steer_angle(self) -> float:
        """Road-wheel angle ``X / l_arm``, rad."""
        return self.position / self.g.steering_arm

    def measure_current(self, sample_period: float) -> float:
        """One sample of the current sensor, A (draws from the actuator's generator)."""
        sp, rp = self.sp, self.rp
        if self.colored is None:
            self.colored = GaussMarkov(sp.current_colored_noise, sp.current_colored_time_constant, sample_period)
        elif not self.colored.same_step(sample_period):
            self.colored.resample(sample_period)
        draw = self.noise.draw
        w_white, w_col = draw(), draw()
        electrical_angle = rp.motor_pole_pairs * rp.motor_to_rack_ratio * self.position
        ripple = sp.commutation_ripple * abs(self.current) * math.cos(6.0 * electrical_angle)
        value = self.current + sp.current_offset + ripple + sp.current_noise * w_white + self.colored.step(w_col)
        return quantize(value, sp.current_resolution)

    def measure_position(self) -> float:
        """Rack position from the motor angle sensor, m."""
        return quantize(self.position, self.sp.rack_position_resolution)
