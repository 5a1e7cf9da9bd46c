"""The product's fusion: a force-based model torque, an online trail, and a complementary filter
with the DO.

Why not the paper's filter
--------------------------
The paper's Kalman filter (:mod:`sbw_estimator.fusion`, kept as the variant ``fusion_paper``)
predicts the lateral velocity and yaw rate with a linear bicycle model whose stiffness k_eq is
read from a table measured on a dry road. Wherever the car is not that car on that road (ice, a
worn tire, a loaded car, a road whose torque is not in the bicycle model) the prediction is wrong,
and the filter weighs it by an R tuned on the calibration roads. This branch does not predict the
tire at all: it measures the front axle's lateral force and lets the DO say how much torque that
force makes.

Model branch
------------
The two body equations of the single-track model, ``m a_y = F_yf + F_yr`` and
``I_z r' = a F_yf - b F_yr``, give the front axle's lateral force from what the IMU measures,
without any tire stiffness:

    F_yf = (m b a_y + I_z r') / l,        l = a + b.

Here a_y is the specific force of the tire forces at the CG, ``f_y = (F_yf + F_yr) / m``. The
accelerometer does not measure it: it sits on the sprung mass, at ``x_i`` ahead of the CG and
``h_i`` above the roll axis, and rolls with the body, so (small angles)

    a_y,meas = f_y + g phi - h_i phi'' + x_i r',

and on the bench's default car the roll terms are not small: a steady gradient of 0.75 deg per
m/s2 adds 13 % of the reading, and at the roll resonance (1.4 Hz) ``h_i phi''`` alone is of the
order of f_y. The roll follows the one-degree-of-freedom model of the data sheet (gradient
``roll_gradient`` G, natural frequency ``roll_frequency`` w_n, damping ratio
``roll_damping_ratio`` z), ``phi'' = w_n^2 (G f_y - phi) - 2 z w_n phi'``; substituted into the
measurement, each sample's f_y follows in closed form,

    f_y = (a_y,meas - x_i r' - (g + h_i w_n^2) phi - 2 z w_n h_i phi') / (1 - h_i w_n^2 G),

and then phi and phi' advance (semi-implicit Euler). The inversion is stable: its poles are the
zeros of the roll's ``a_y,meas / f_y``, in the left half plane while ``h_i w_n^2 G < 1``
(0.53 here; the parameters refuse 0.9 and above). ``roll_gradient = 0`` turns it off. The road
bank needs nothing: on a bank the tires carry the gravity component, and f_y is what they carry.

a_y and r pass through two cascaded first-order low passes each (``accel_time_constant`` and
``model_time_constant``) before all this, and r' is the difference quotient of the smoothed r.
Their group delays (two time constants each) are the model's lag, which is what the fusion's
output has above the crossover: at 2 Hz, 17 ms of lag is an error of a fifth of the torque. The
yaw rate's difference quotient needs the heavier smoothing (its noise grows as tau^-3/2); a_y
does not, so the two are tuned apart. The model torque is the force times
the total trail t (caster plus pneumatic trail) over the steering ratio, ``T_m = t_hat F_yf / i_s``.

Online trail
------------
The pneumatic trail falls as the front tires near their limit (the steering goes light before
the force peaks), so t is estimated online from the model's agreement with the DO. The DO follows
the rack load through a first-order lag of its own bandwidth L, so the regressor is the model's
force passed through the same lag, ``phi = L / (s + L) (F_yf / i_s)``, and ``t_hat`` minimises the
exponentially weighted squares ``sum lambda^k (T_do - t phi)^2`` over a memory ``trail_memory``
(``lambda = exp(-dt / trail_memory)``), regularised towards the calibrated linear trail ``t_0``,
``model_trail`` (fitted in the circular test on the roll-compensated a_y, as this branch reads
it) with the weight of a constant force ``trail_prior_force`` seen over the whole memory (so that
straight running, where the trail is not observable, returns it to ``t_0``). It is bounded to
``[0, 2 t_0]``. The memory is tuned with the crossover on the calibration manoeuvres; a second
estimate of the same form with the memory ``grip_memory`` (about a second: what a driver feels
of the steering going light) gives the grip output, whose ratio ``t_grip / t_0`` is the output
``trail_ratio``.

Complementary filter
--------------------
With the DO written as ``T_do = G_L T + n`` (``G_L = L / (s + L)``, n its noise) and the model as
``T_m = T + e`` (e its error: the trail's lag, mass and sensor errors, the road's torque it does
not see, all mostly slow), the fusion is

    T_f = F T_do + (1 - G_c) T_m,     G_c = w_c / (s + w_c),     F = G_c / G_L,

so that ``T_f = T + F n + (1 - G_c) e``: the DO's low frequencies (its lag undone: ``F G_L = G_c``)
and the model's high frequencies, crossing over at ``fusion_crossover`` ``w_c``, and the DO's noise
above ``w_c`` cut to ``w_c / L``. Written with one state,

    T_f = T_m + (w_c / L) T_do + q,        q = G_c ((1 - w_c / L) T_do - T_m),

(q advanced exactly for its input held over the sample). At DC ``T_f = T_do``: the fusion inherits
the DO's steady accuracy and improves its lag and its noise. It is a Kalman filter's steady state
for the noise model above (a random-walk torque measured through the DO's lag, and a model bias
that drifts): the complementary form keeps one tunable crossover instead of four variances.

Grip
----
``front_grip_utilization`` (1) is the front axle's force over an estimate of its limit,
``|F_yf| / F_max``. ``grip_table`` holds pairs of (utilisation, trail ratio) measured in the
circular test (utilisation there is |a_y| over the test's largest steady |a_y|, the front axle's
limit on an understeering car), and ``front_force_limit`` the front force at that limit on the
test's road. The pneumatic trail falls only near the limit (the table's trail ratio stays within
a few per cent of 1 up to about 0.7), so the table tells the utilisation only there: where
``trail_ratio`` reads a utilisation of at least ``GRIP_INFORMATIVE`` (0.7), ``F_max`` follows
``|phi| i_s / table(trail_ratio)`` (the trail's own regressor, so both see the same lag) with the
time constant ``GRIP_ADAPT_TIME``; elsewhere it relaxes towards ``front_force_limit`` with
``GRIP_RELAX_TIME``. These three constants were chosen, not tuned: 0.7 is where the table's
ratio has fallen by 5 %, well outside the ratio estimate's scatter; 0.3 s adapts within a lane
change; 5 s forgets a patch of ice within a few of them. The plant's truth is
``front_grip_utilization_true``.

Start-up and gaps: the filters start at the present sample, the roll and ``q`` at their steady
state, so ``T_f = T_do`` at the first sample. Below ``min_speed`` the branch stands down and
``T_f`` is the DO's; after a gap of rejected samples the smoothing of a_y and r restarts at the
next sample (no derivative across the gap), and the roll, q and the trail estimates go on from
where they stopped (restarting the roll and q at their steady state instead recovered more
slowly from gaps of 1-100 samples on a 0.5 Hz sine steer: 0.35 against 0.03 N.m of deviation
from the clean run 0.2 s after a 10-sample gap).
"""

from __future__ import annotations

import math

from .params import EstimatorParameters, interpolate, parse_grip_table

GRAVITY = 9.81
"""m/s2, as the bench's plant takes it."""
GRIP_INFORMATIVE = 0.7
"""The utilisation from which the trail ratio is taken to tell the front axle's limit (1)."""
GRIP_ADAPT_TIME = 0.3
"""s, time constant of the limit estimate where the trail tells it."""
GRIP_RELAX_TIME = 5.0
"""s, time constant of its return to ``front_force_limit`` elsewhere."""


class GripTable:
    """Front-axle utilisation (1) from the trail ratio: piecewise linear, clamped to the table."""

    def __init__(self, text: str) -> None:
        util, ratio = parse_grip_table(text)
        # interpolate on the trail ratio, increasing (the table falls with utilisation)
        pairs = sorted(zip(ratio, util, strict=True))
        self.ratio = tuple(r for r, _ in pairs)
        self.util = tuple(u for _, u in pairs)

    def __call__(self, trail_ratio: float) -> float:
        return interpolate(self.ratio, self.util, trail_ratio)


class ForceFusion:
    """The fusion of the module docstring, one sample at a time."""

    def __init__(self, p: EstimatorParameters) -> None:
        self.p = p
        wheelbase = p.cg_to_front_axle + p.cg_to_rear_axle
        self._ay_gain = p.mass * p.cg_to_rear_axle / wheelbase / p.steering_ratio  # (N.m per m) / (m/s2)
        self._r_gain = p.yaw_inertia / wheelbase / p.steering_ratio
        # the roll model: phi'' = w2 (G f_y - phi) - c1 phi'; the reading's roll terms
        w = 2.0 * math.pi * p.roll_frequency
        h = p.imu_height_above_roll_axis
        self._roll = p.roll_gradient > 0.0
        self._w2g, self._w2, self._c1 = w * w * p.roll_gradient, w * w, 2.0 * p.roll_damping_ratio * w
        self._imu_x = p.imu_position_x
        self._phi_gain = GRAVITY + h * w * w
        self._rate_gain = h * self._c1
        self._inverse = 1.0 / (1.0 - h * self._w2g) if self._roll else 1.0
        self.trail0 = p.model_trail
        self.L = p.observer_bandwidth
        self.wc = p.fusion_crossover
        self._share = self.wc / self.L
        self.grip = GripTable(p.grip_table)
        self.force_limit = p.front_force_limit
        self._ratio = p.steering_ratio
        self._dt = -1.0
        self.reset()

    def reset(self) -> None:
        """Stand down: the next active sample starts every filter anew."""
        self.started = self._restart = False
        self.a1 = self.a2 = self.r1 = self.r2 = 0.0
        self.roll = self.roll_rate = 0.0
        self.force_max = self.force_limit
        self.phi = self.sxx = self.sxy = self.gxx = self.gxy = 0.0
        self.q = 0.0
        self.trail = self.grip_trail = self.trail0
        self.force_torque = 0.0  # F_yf / i_s, N.m per m of trail
        self.model_torque = 0.0

    def restart(self) -> None:
        """After a gap: the next sample restarts the smoothing of a_y and r (no derivative across the
        gap); the roll, q and the trail estimates go on from where they stopped."""
        self._restart = True

    def _coefficients(self, dt: float) -> None:
        p = self.p
        self._dt = dt
        self._bm = math.exp(-dt / p.model_time_constant)
        self._ba = math.exp(-dt / p.accel_time_constant)
        self._bl = math.exp(-self.L * dt)
        self._bc = math.exp(-self.wc * dt)
        prior = p.trail_prior_force / p.steering_ratio
        self._lam = lam = math.exp(-dt / p.trail_memory)
        self._prior = prior * prior / (1.0 - lam)
        self._adapt, self._relax = 1.0 - math.exp(-dt / GRIP_ADAPT_TIME), 1.0 - math.exp(-dt / GRIP_RELAX_TIME)
        self._glam = glam = math.exp(-dt / p.grip_memory)
        self._gprior = prior * prior / (1.0 - glam)

    def step(self, yaw_rate: float, lateral_accel: float, torque_do: float, dt: float) -> float:
        """Advance one sample of ``dt`` s (speed above ``min_speed``); return T_f, N.m."""
        if dt != self._dt:
            self._coefficients(dt)
        if not self.started:
            return self._start(yaw_rate, lateral_accel, torque_do)
        if self._restart:
            self._restart = False
            self.a1 = self.a2 = a2 = lateral_accel
            self.r1 = self.r2 = yaw_rate
            rate = 0.0
        else:
            # (written out with locals: this runs every sample of the FMU)
            ba, bm = self._ba, self._bm
            self.a1 = a1 = ba * self.a1 + (1.0 - ba) * lateral_accel
            self.a2 = a2 = ba * self.a2 + (1.0 - ba) * a1
            self.r1 = r1 = bm * self.r1 + (1.0 - bm) * yaw_rate
            r2 = bm * self.r2 + (1.0 - bm) * r1
            rate = (r2 - self.r2) / dt
            self.r2 = r2
        specific = a2 - self._imu_x * rate
        if self._roll:
            roll, roll_rate = self.roll, self.roll_rate
            specific = (specific - self._phi_gain * roll - self._rate_gain * roll_rate) * self._inverse
            roll_rate += (self._w2g * specific - self._w2 * roll - self._c1 * roll_rate) * dt
            self.roll, self.roll_rate = roll + roll_rate * dt, roll_rate
        self.specific_force = specific
        self.force_torque = force = self._ay_gain * specific + self._r_gain * rate  # F_yf / i_s
        bl = self._bl
        self.phi = phi = bl * self.phi + (1.0 - bl) * force
        pp, py = phi * phi, phi * torque_do
        lam, glam, t0 = self._lam, self._glam, self.trail0
        self.sxx = sxx = lam * self.sxx + pp
        self.sxy = sxy = lam * self.sxy + py
        self.gxx = gxx = glam * self.gxx + pp
        self.gxy = gxy = glam * self.gxy + py
        trail = (sxy + self._prior * t0) / (sxx + self._prior)
        self.trail = trail = 0.0 if trail < 0.0 else (2.0 * t0 if trail > 2.0 * t0 else trail)
        grip = (gxy + self._gprior * t0) / (gxx + self._gprior)
        self.grip_trail = 0.0 if grip < 0.0 else (2.0 * t0 if grip > 2.0 * t0 else grip)
        self.model_torque = model = trail * force
        bc, share = self._bc, self._share
        self.q = q = bc * self.q + (1.0 - bc) * ((1.0 - share) * torque_do - model)
        return model + share * torque_do + q

    def _start(self, yaw_rate: float, lateral_accel: float, torque_do: float) -> float:
        """The first active sample: every filter at its steady state for the present reading,
        so that T_f = T_do (the trail estimates keep what they have)."""
        self._restart = False
        self.a1 = self.a2 = lateral_accel
        self.r1 = self.r2 = yaw_rate
        specific = lateral_accel
        if self._roll:  # the steady roll of the present reading: a = f_y (1 + g G)
            gain = self._w2g / self._w2
            specific = lateral_accel / (1.0 + GRAVITY * gain)
            self.roll, self.roll_rate = gain * specific, 0.0
        self.specific_force = specific
        self.force_torque = self.phi = force = self._ay_gain * specific
        self.model_torque = model = self.trail * force
        self.q = (1.0 - self._share) * torque_do - model
        self.started = True
        return torque_do

    @property
    def trail_ratio(self) -> float:
        """The grip estimate's trail over the calibrated one, t_grip / t_0 (1)."""
        return self.grip_trail / self.trail0

    def utilization(self) -> float:
        """Advance the front axle's limit estimate by the last sample and return the estimated
        utilisation ``|F_yf| / F_max`` (1, at most 1); see the module docstring."""
        from_table = self.grip(self.grip_trail / self.trail0)
        limit = self.force_limit
        if from_table >= GRIP_INFORMATIVE:
            target = min(abs(self.phi) * self._ratio / from_table, limit)
            self.force_max += (target - self.force_max) * self._adapt
        else:
            self.force_max += (limit - self.force_max) * self._relax
        share = abs(self.force_torque) * self._ratio / self.force_max
        return share if share < 1.0 else 1.0
