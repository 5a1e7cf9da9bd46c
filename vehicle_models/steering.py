"""Steering geometry: from tire forces to the kingpin moment, the rack force and T_std.

Conventions of ``docs/method.md`` (ISO 8855, z up, steer angle positive to the
left). A moment "about the kingpin" is positive when it turns the wheels to the left; the
*resisting* kingpin moment ``M_kp`` is its negative, so that in a steady left turn
``M_kp > 0``. The rack load force is ``F_rack = M_kp / l_arm`` (both tie rods together,
small angles) and the steering feedback torque is ``T_std = F_rack l_arm / i_s``.

The moments of each wheel's contact-patch forces about its kingpin axis (axis tilted by
the kingpin inclination ``sigma`` inwards and the caster angle ``nu`` rearwards, meeting
the ground ``caster_trail`` ahead of and ``scrub_radius`` inboard of the contact centre),
to first order in the angles (Gillespie, Fundamentals of Vehicle Dynamics, 1992, ch. 8):

- lateral force:        ``-t_c F_y``                        (each wheel)
- tire aligning moment: ``+M_z``                            (ISO z moment of the tire)
- longitudinal force:   ``-d F_x`` (left), ``+d F_x`` (right)
- vertical force:       ``-d F_z (sin nu cos delta + sin sigma sin delta)`` (left),
                        ``+d F_z (sin nu cos delta - sin sigma sin delta)`` (right)

so unequal left/right loads and rolling resistances on an uneven road put a moment on the
rack even at zero steer (kickback), and the kingpin inclination centres the steering.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .params import default_set, quantity, validate

_D = default_set("steering")


@dataclass(frozen=True)
class SteeringLinkage:
    """Steering ratio and steering arm: what links handwheel, rack and road wheels.

    Attributes
    ----------
    steering_ratio : float
        Overall ratio i_s of handwheel angle to road-wheel angle, -.
    steering_arm : float
        l_arm, rack displacement per road-wheel angle, m (X = l_arm delta).
    """

    steering_ratio: float = quantity(_D["steering_ratio"], "1", "overall steering ratio i_s (handwheel / road wheel)", low=1.0, high=100.0)
    steering_arm: float = quantity(_D["steering_arm"], "m", "steering arm l_arm: rack displacement per road-wheel angle", low=1e-3, high=1.0)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class KingpinGeometry:
    """Front-axle kingpin geometry.

    Attributes
    ----------
    caster_trail : float
        Mechanical trail t_c, m.
    scrub_radius : float
        Kingpin offset at ground d, m.
    kingpin_inclination : float
        sigma, rad.
    caster_angle : float
        nu, rad.
    """

    caster_trail: float = quantity(_D["caster_trail"], "m", "mechanical (caster) trail", low=-0.1, high=0.2)
    scrub_radius: float = quantity(_D["scrub_radius"], "m", "kingpin offset at ground (scrub radius)", low=-0.1, high=0.1)
    kingpin_inclination: float = quantity(_D["kingpin_inclination"], "rad", "kingpin inclination angle", low=-0.5, high=0.5)
    caster_angle: float = quantity(_D["caster_angle"], "rad", "caster angle", low=-0.5, high=0.5)

    def __post_init__(self) -> None:
        validate(self)


def resisting_kingpin_moment(
    g: KingpinGeometry,
    delta: float,
    fy_left: float,
    fy_right: float,
    mz_left: float,
    mz_right: float,
    fx_left: float,
    fx_right: float,
    fz_left: float,
    fz_right: float,
) -> float:
    """Total resisting moment of both front wheels about their kingpins, N.m.

    Parameters
    ----------
    g
        Kingpin geometry.
    delta
        Road-wheel angle, rad.
    fy_left, fy_right
        Lateral tire forces in the wheel frame, N (positive to the left).
    mz_left, mz_right
        Tire aligning moments (ISO z moments), N.m.
    fx_left, fx_right
        Longitudinal tire forces in the wheel frame, N (positive forward).
    fz_left, fz_right
        Vertical tire loads, N (positive).

    Returns
    -------
    float
        ``M_kp``, positive when it resists a positive (left) steer.
    """
    d = g.scrub_radius
    sin_nu_cos = math.sin(g.caster_angle) * math.cos(delta)
    sin_sig_sin = math.sin(g.kingpin_inclination) * math.sin(delta)
    m_steer = (
        -g.caster_trail * (fy_left + fy_right)
        + mz_left
        + mz_right
        - d * (fx_left - fx_right)
        - d * fz_left * (sin_nu_cos + sin_sig_sin)
        + d * fz_right * (sin_nu_cos - sin_sig_sin)
    )
    return -m_steer


def rack_force_from_moment(g: SteeringLinkage, m_kp: float) -> float:
    """Rack load force ``F_rack = M_kp / l_arm``, N (positive pushes the rack to the right-steer side)."""
    return m_kp / g.steering_arm


def feedback_torque(g: SteeringLinkage, rack_force: float) -> float:
    """Steering feedback torque ``T_std = F_rack l_arm / i_s``, N.m (docs/method.md)."""
    return rack_force * g.steering_arm / g.steering_ratio
