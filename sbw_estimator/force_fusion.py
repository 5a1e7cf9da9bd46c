"""The product's fusion (``torque_fusion``): a model torque from the force the IMU measures and the force
DR computes, corrected by the DO where the DO is believed and the model is in doubt.

docs/fusion.md gives what the recorded signals showed each input to be good for, and the
equations; this docstring is their summary, in the code's names.

Model torque
------------
The force model (the landed fusion's) gives the front axle's lateral force from the IMU without a
tire stiffness, ``F_yf = (m b f_y + I_z r') / l``, where the specific force ``f_y`` is the
accelerometer's reading with the body's roll taken out (data-sheet roll model: gradient G,
frequency w_n, damping z; the sensor ``x_i`` ahead of the CG and ``h_i`` above the roll axis),

    f_y = (a_y,meas - x_i r' - (g + h_i w_n^2) phi - 2 z w_n h_i phi') / (1 - h_i w_n^2 G),

phi and phi' advanced each sample (semi-implicit Euler), a_y and r each through two first-order low
passes (``accel_time_constant``, ``model_time_constant``), r' the difference quotient of the smoothed
r; ``m_f = t_0 F_yf / i_s`` with the circle test's trail ``t_0`` (``model_trail``).

DR's linear-tire torque (:attr:`sbw_estimator.dr.Reconstruction.torque_linear`) leads the truth by
the tire's relaxation: it is delayed by a first-order lag of time constant ``sigma / u``
(``dr_relaxation_length``), ``m_d``. The model torque is

    M = m_f + w (m_d - m_f),    w = dr_weight (1 - min(1, |ln g| / ln g_tol(u))) s_r,
    ln g_tol(u) = ln dr_consistency_ratio + (ln dr_linear_consistency_ratio - ln dr_consistency_ratio)
                  max(0, 1 - u / DR_LINEAR_UTILIZATION),

``g`` the regression of ``m_d`` on ``m_f`` over ``dr_consistency_time`` (regularised by the torque of
:data:`CONSISTENCY_FORCE`), ``u`` the estimated front-axle utilisation of the previous sample (the
grip output, below), ``s_r`` 1 on a smooth road falling to 0 as the RMS of ``m_f`` minus the
lag-matched ``m_d`` above about 20 Hz rises from ``roughness_threshold`` by ``roughness_width``.
In the linear range the two models may disagree by the car's load (which the force model's
``m a_y`` carries whole and DR's lateral equation half) without DR being wrong; near the limit a
disagreement is DR's linear tire leaving its range.

Corrections from the DO
-----------------------
``rho = 1 / (1 + stiction_factor exp(-(|v_s| / stiction_velocity)^2))``, the DO's reliability from
friction velocity ``v_s`` (the rack at rest: its friction unknown). Through the DO's lag,
``phi_M = L / (s + L) M``:

- the model gain ``k``: a scalar Kalman filter on ``T_do = k phi_M``, random walk
  ``gain_process_noise + gain_limit_process_noise u^4`` (the trail is constant in the linear range
  and falls fast near the limit), return to 1 over ``trail_memory``, measurement variance
  ``DO_NOISE_VARIANCE / rho``; applied beyond ``gain_significance`` standard deviations,
  ``k_a = 1 + soft(k - 1, z sqrt(P))``;
- the offset: ``c_m``, the mean of ``T_do - k_a phi_M`` over ``offset_memory`` (weighted by rho), applied
  beyond the current sensor's offset as torque, ``c = soft(c_m, current_offset G K l_arm / i_s)``;
- ``T_m = k_a M + c`` (the output ``torque_model``) and the complementary filter

      T_f = T_m + (w_c / L) T_do + q,    q = G_c ((1 - w_c / L) T_do - T_m),    G_c = w_c / (s + w_c),

  (q advanced exactly for its input held over the sample; at DC ``T_f = T_do``) with the crossover

      w_c = (fusion_crossover + (doubt_crossover - fusion_crossover) doubt) rho,   at most L / 2,
      doubt = max(x^2, min(1, |ln g| / ln g_tol(u)), 1 - s_r),

  ``x`` the low-passed innovation ``e`` (``innovation_time_constant``, weighted by rho) beyond
  :data:`INNOVATION_FLOOR` as a share of :data:`INNOVATION_SCALE` minus it, clipped to [0, 1].

Grip
----
``front_grip_utilization`` (1) is the front axle's force over an estimate of its limit,
``|F_yf| / F_max``. ``grip_table`` holds pairs of (utilisation, trail ratio) measured in the
circular test (utilisation there is |a_y| over the test's largest steady |a_y|, the front axle's
limit on an understeering car), and ``front_force_limit`` the front force at that limit on the
test's road. A trail estimate ``t_grip`` minimises ``sum lambda^k (T_do - t phi)^2`` with
``phi = L / (s + L) (F_yf / i_s)`` and ``lambda = exp(-dt / grip_memory)``, regularised towards
``t_0`` with the weight of a constant force ``trail_prior_force`` over the whole memory and bounded to
``[0, 2 t_0]``; ``trail_ratio = t_grip / t_0``. The pneumatic trail falls only near the limit (the
table's ratio stays within a few per cent of 1 up to about 0.7), so the table tells the utilisation
only there: where ``trail_ratio`` reads a utilisation of at least ``GRIP_INFORMATIVE`` (0.7),
``F_max`` follows ``|phi| i_s / table(trail_ratio)`` with the time constant ``GRIP_ADAPT_TIME``;
elsewhere it relaxes towards ``front_force_limit`` with ``GRIP_RELAX_TIME``. These three constants
were chosen, not tuned: 0.7 is where the table's ratio has fallen by 5 %, well outside the ratio
estimate's scatter; 0.3 s adapts within a lane change; 5 s forgets a patch of ice within a few of
them. The limit estimate advances at the end of each sample, and that sample's utilisation is the
one the next sample's DR tolerance and gain noise read. The plant's truth is
``front_grip_utilization_true``.

Start-up and gaps: the filters start at the present sample, so that ``T_f = T_m`` (the model's
torque, not the DO's) at the first sample. Below ``min_speed`` the branch stands down and ``T_f``
is the DO's; after a gap of rejected samples the smoothing of a_y and r and the roughness filters
restart at the next sample (no derivative across the gap), and the roll, the relaxed DR, q, the
gain, the offset and the trail estimates go on from where they stopped.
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
DR_LINEAR_UTILIZATION = 0.5
"""The estimated front-axle utilisation (1) from which DR's consistency tolerance is
``dr_consistency_ratio``; below it the tolerance's logarithm rises linearly to that of
``dr_linear_consistency_ratio`` at 0. In the circle test the trail ratio is within 0.5 % of 1 up to
a utilisation of 0.53: below it the linear tire of DR holds, and a disagreement with the force model
there is the force model's as likely as DR's (the car's load, which the force model carries whole
and DR half)."""
CONSISTENCY_FORCE = 300.0
"""N, the front force below which DR's ratio to the force model reads 1 (a regularisation of the
ratio in straight running, where both are noise)."""
ROUGHNESS_LAG = 0.01
"""s, time constant of each of the two low passes that give the relaxed DR torque the force
model's lag before the two are compared for road roughness."""
ROUGHNESS_HIGH_PASS = 0.005
"""s, time constant of each of the two low passes whose complement is the roughness residual's
high pass (above about 20 Hz, where no steering input reaches)."""
ROUGHNESS_TIME = 0.5
"""s, time constant of the mean square of the roughness residual."""
INNOVATION_FLOOR = 0.4
"""N.m, the low-passed innovation below which it raises no crossover: the DO's own error through
that low pass (about 0.8 N.m correlated over 80 ms, averaged over 0.5 s)."""
INNOVATION_SCALE = 1.0
"""N.m, the low-passed innovation at which its crossover boost is full."""
DO_NOISE_VARIANCE = 100.0
"""(N.m)2, the DO's error variance as the model gain's filter takes it per sample: about 0.8 N.m
of error (current noise, friction) correlated over 80 ms, at 1 kHz."""
GAIN_PRIOR_VARIANCE = 0.01
"""1, the model gain's variance at reset (a standard deviation of 0.1)."""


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
        self.grip = GripTable(p.grip_table)
        self.force_limit = p.front_force_limit
        self._ratio = p.steering_ratio
        # the model branch's blend of the force model with the relaxed DR
        self._dr_weight = p.dr_weight
        self._log_ratio = math.log(p.dr_consistency_ratio)
        self._log_linear = math.log(p.dr_linear_consistency_ratio)
        regularisation = CONSISTENCY_FORCE * p.model_trail / p.steering_ratio
        self._consistency_floor = regularisation * regularisation
        self._rough_low = p.roughness_threshold
        self._rough_high = p.roughness_threshold + p.roughness_width
        # the model gain's significance and the offset's dead zone (the current sensor's offset as torque)
        self._z = p.gain_significance
        self._dead = (abs(p.current_offset) * p.motor_to_rack_ratio * p.motor_torque_constant * p.steering_arm
                      / p.steering_ratio)
        # the crossover's schedule
        self._wc0 = p.fusion_crossover
        self._wdoubt = p.doubt_crossover
        self._dt = -1.0
        self.reset()

    def reset(self) -> None:
        """Stand down: the next active sample starts every filter anew."""
        self.started = self._restart = self._restart_rough = False
        self.a1 = self.a2 = self.r1 = self.r2 = 0.0
        self.roll = self.roll_rate = 0.0
        self.force_max = self.force_limit
        self.grip_utilization = 0.0
        self.phi = self.gxx = self.gxy = 0.0
        self.grip_trail = self.trail0
        self.relaxed = self.cxx = self.cxy = 0.0
        self.lag1 = self.lag2 = self.hp1 = self.hp2 = self.roughness_power = 0.0
        self.dr_share = 0.0
        self.phi_model = 0.0
        self.gain, self.gain_variance, self.applied_gain = 1.0, GAIN_PRIOR_VARIANCE, 1.0
        self.offset_mean = self.offset = 0.0
        self.innovation = 0.0
        self.crossover = self._wc0
        self.doubt = 0.0
        self.q = 0.0
        self.force_torque = 0.0  # F_yf / i_s, N.m per m of trail
        self.model = self.model_torque = 0.0

    def restart(self) -> None:
        """After a gap: the next sample restarts the smoothing of a_y and r (no derivative across the
        gap) and the roughness residual's filters; the roll, the relaxed DR torque, q and the gain and
        trail estimates go on from where they stopped."""
        self._restart = self._restart_rough = True

    def _coefficients(self, dt: float) -> None:
        p = self.p
        self._dt = dt
        self._bm = math.exp(-dt / p.model_time_constant)
        self._ba = math.exp(-dt / p.accel_time_constant)
        self._bl = math.exp(-self.L * dt)
        self._bg = math.exp(-dt / p.dr_consistency_time)
        self._blag = math.exp(-dt / ROUGHNESS_LAG)
        self._bhp = math.exp(-dt / ROUGHNESS_HIGH_PASS)
        self._brough = math.exp(-dt / ROUGHNESS_TIME)
        self._ak = math.exp(-dt / p.trail_memory)
        self._qk = p.gain_process_noise * dt
        self._qlim = p.gain_limit_process_noise * dt
        self._be = 1.0 - math.exp(-dt / p.innovation_time_constant)
        self._bo = 1.0 - math.exp(-dt / p.offset_memory)
        prior = p.trail_prior_force / p.steering_ratio
        self._adapt, self._relax = 1.0 - math.exp(-dt / GRIP_ADAPT_TIME), 1.0 - math.exp(-dt / GRIP_RELAX_TIME)
        self._glam = glam = math.exp(-dt / p.grip_memory)
        self._gprior = prior * prior / (1.0 - glam)

    def step(self, yaw_rate: float, lateral_accel: float, torque_do: float, dt: float, speed: float,
             torque_dr: float, rack_speed: float) -> float:
        """Advance one sample of ``dt`` s (``speed`` above ``min_speed``, m/s) with DR's linear-tire
        torque ``torque_dr`` (N.m) and the DO's friction velocity ``rack_speed`` (m/s); return T_f, N.m."""
        if dt != self._dt:
            self._coefficients(dt)
        if not self.started:
            return self._start(yaw_rate, lateral_accel, torque_do, speed, torque_dr, rack_speed)
        p = self.p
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
        force = self._force(a2, rate, dt)
        bl = self._bl
        # the grip estimate's trail: the DO against the force model through the DO's lag
        self.phi = phi = bl * self.phi + (1.0 - bl) * force
        glam = self._glam
        self.gxx = gxx = glam * self.gxx + phi * phi
        self.gxy = gxy = glam * self.gxy + phi * torque_do
        t0 = self.trail0
        grip = (gxy + self._gprior * t0) / (gxx + self._gprior)
        self.grip_trail = 0.0 if grip < 0.0 else (2.0 * t0 if grip > 2.0 * t0 else grip)
        # the model branch: the force model's torque and DR's, relaxed like the tire's force
        mf = t0 * force
        b = math.exp(-dt * speed / p.dr_relaxation_length)
        self.relaxed = md = b * self.relaxed + (1.0 - b) * torque_dr
        bg = self._bg
        self.cxy = cxy = bg * self.cxy + (1.0 - bg) * (mf * md)
        self.cxx = cxx = bg * self.cxx + (1.0 - bg) * (mf * mf)
        if self._restart_rough:
            self._restart_rough = False
            self.lag1 = self.lag2 = md
            self.hp1 = self.hp2 = mf - md
        else:
            blag, bhp = self._blag, self._bhp
            self.lag1 = lag1 = blag * self.lag1 + (1.0 - blag) * md
            self.lag2 = lag2 = blag * self.lag2 + (1.0 - blag) * lag1
            residual = mf - lag2
            self.hp1 = hp1 = bhp * self.hp1 + (1.0 - bhp) * residual
            self.hp2 = hp2 = bhp * self.hp2 + (1.0 - bhp) * hp1
            high = residual - hp2
            brough = self._brough
            self.roughness_power = brough * self.roughness_power + (1.0 - brough) * (high * high)
        self.model = model = self._blend(mf, md, cxy, cxx)
        # how far the DO is to be believed this sample: not where the rack stands still
        v = rack_speed / p.stiction_velocity
        self.reliability = omega = 1.0 / (1.0 + p.stiction_factor * math.exp(-v * v))
        # the model gain: the DO against the model through the DO's lag (a scalar Kalman filter)
        self.phi_model = phi_m = bl * self.phi_model + (1.0 - bl) * model
        ak = self._ak
        gain = 1.0 + ak * (self.gain - 1.0)
        u2 = self.grip_utilization * self.grip_utilization
        var = ak * ak * self.gain_variance + self._qk + self._qlim * (u2 * u2)
        s = phi_m * phi_m * var + DO_NOISE_VARIANCE / omega
        k = var * phi_m / s
        gain += k * (torque_do - gain * phi_m)
        var -= k * phi_m * var
        self.gain, self.gain_variance = gain, var
        # ... applied where it is significant: its excess over gain_significance standard deviations
        excess, band = gain - 1.0, self._z * math.sqrt(var)
        applied = 1.0 + (excess - band if excess > band else (excess + band if excess < -band else 0.0))
        self.applied_gain = applied
        residual = torque_do - applied * phi_m
        # the offset: the residual's mean, beyond what the current sensor's own offset explains
        self.offset_mean = mean = self.offset_mean + self._bo * omega * (residual - self.offset_mean)
        dead = self._dead
        self.offset = offset = mean - dead if mean > dead else (mean + dead if mean < -dead else 0.0)
        self.innovation = e = self.innovation + self._be * omega * ((residual - offset) - self.innovation)
        self.model_torque = tm = applied * model + offset
        # the complementary filter: the DO below the scheduled crossover, the model above it
        wc = self._schedule(e, omega)
        share = wc / self.L
        bc = math.exp(-wc * dt)
        self.q = q = bc * self.q + (1.0 - bc) * ((1.0 - share) * torque_do - tm)
        self._limit()
        return tm + share * torque_do + q

    def _force(self, a2: float, rate: float, dt: float) -> float:
        """F_yf / i_s from the smoothed a_y and the yaw acceleration (the roll advanced by dt)."""
        specific = a2 - self._imu_x * rate
        if self._roll:
            roll, roll_rate = self.roll, self.roll_rate
            specific = (specific - self._phi_gain * roll - self._rate_gain * roll_rate) * self._inverse
            roll_rate += (self._w2g * specific - self._w2 * roll - self._c1 * roll_rate) * dt
            self.roll, self.roll_rate = roll + roll_rate * dt, roll_rate
        self.specific_force = specific
        self.force_torque = force = self._ay_gain * specific + self._r_gain * rate
        return force

    def _blend(self, mf: float, md: float, cxy: float, cxx: float) -> float:
        """The model torque before its gain: the force model's ``mf`` with DR's ``md`` blended in
        by the share :attr:`dr_share` (N.m)."""
        floor = self._consistency_floor
        ratio = (cxy + floor) / (cxx + floor)
        # the tolerance: dr_consistency_ratio near the limit, wider in the linear range
        linear = 1.0 - self.grip_utilization / DR_LINEAR_UTILIZATION
        tolerance = self._log_ratio + ((self._log_linear - self._log_ratio) * linear if linear > 0.0 else 0.0)
        self.consistency = deviation = abs(math.log(ratio)) / tolerance if ratio > 0.0 else 1.0
        rough = math.sqrt(self.roughness_power)
        low, high = self._rough_low, self._rough_high
        self.smooth = smooth = 1.0 if rough <= low else (0.0 if rough >= high else (high - rough) / (high - low))
        self.dr_share = share = self._dr_weight * (1.0 - deviation if deviation < 1.0 else 0.0) * smooth
        return mf + share * (md - mf)

    def _schedule(self, innovation: float, omega: float) -> float:
        """The crossover of this sample, rad/s: from ``fusion_crossover`` towards ``doubt_crossover`` as
        far as the model is in doubt (:attr:`doubt`), times the DO's reliability ``omega``."""
        x = (abs(innovation) - INNOVATION_FLOOR) / (INNOVATION_SCALE - INNOVATION_FLOOR)
        x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
        doubt = x * x
        deviation = self.consistency if self.consistency < 1.0 else 1.0
        if deviation > doubt:
            doubt = deviation
        if 1.0 - self.smooth > doubt:
            doubt = 1.0 - self.smooth
        self.doubt = doubt
        wc = (self._wc0 + (self._wdoubt - self._wc0) * doubt) * omega
        half = 0.5 * self.L
        self.crossover = wc = wc if wc < half else half
        return wc

    def _start(self, yaw_rate: float, lateral_accel: float, torque_do: float, speed: float, torque_dr: float,
               rack_speed: float) -> float:
        """The first active sample: every filter at its steady state for the present reading, and
        T_f = T_m, the model's torque (the gain, offset and trail estimates keep what they have): the
        DO's first sample carries its noise and the friction of a rack at rest, and a crossover of a
        fraction of a rad/s would keep that for minutes."""
        self._restart = self._restart_rough = False
        self.a1 = self.a2 = lateral_accel
        self.r1 = self.r2 = yaw_rate
        specific = lateral_accel
        if self._roll:  # the steady roll of the present reading: a = f_y (1 + g G)
            gain = self._w2g / self._w2
            specific = lateral_accel / (1.0 + GRAVITY * gain)
            self.roll, self.roll_rate = gain * specific, 0.0
        self.specific_force = specific
        self.force_torque = self.phi = force = self._ay_gain * specific
        mf = self.trail0 * force
        self.relaxed = md = torque_dr
        self.cxy, self.cxx = mf * md, mf * mf
        self.lag1 = self.lag2 = md
        self.hp1 = self.hp2 = mf - md
        self.roughness_power = 0.0
        self.model = model = self._blend(mf, md, self.cxy, self.cxx)
        v = rack_speed / self.p.stiction_velocity
        self.reliability = omega = 1.0 / (1.0 + self.p.stiction_factor * math.exp(-v * v))
        self.phi_model = model
        self.innovation = 0.0
        self.model_torque = tm = self.applied_gain * model + self.offset
        wc = self._schedule(0.0, omega)
        self.q = -(wc / self.L) * torque_do
        self.started = True
        self._limit()
        return tm

    @property
    def trail_ratio(self) -> float:
        """The grip estimate's trail over the calibrated one, t_grip / t_0 (1)."""
        return self.grip_trail / self.trail0

    def utilization(self) -> float:
        """The estimated utilisation of the last sample, ``|F_yf| / F_max`` (1, at most 1); see the
        module docstring."""
        return self.grip_utilization

    def _limit(self) -> None:
        """Advance the front axle's limit estimate by this sample and set :attr:`grip_utilization`
        (which the next sample's DR tolerance and gain noise read)."""
        from_table = self.grip(self.grip_trail / self.trail0)
        limit = self.force_limit
        if from_table >= GRIP_INFORMATIVE:
            target = min(abs(self.phi) * self._ratio / from_table, limit)
            self.force_max += (target - self.force_max) * self._adapt
        else:
            self.force_max += (limit - self.force_max) * self._relax
        share = abs(self.force_torque) * self._ratio / self.force_max
        self.grip_utilization = share if share < 1.0 else 1.0
