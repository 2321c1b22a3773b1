"""State estimation from the rig's accelerometers and the measured suspension travel.

Two estimators, both drift-free under constant accelerometer bias:

:class:`LinearQuarterCarEstimator`
    A discrete Kalman filter (filterpy) on the two-DOF linear quarter car of chapter 2
    (state ``[zs - zu, zs', zu - zr, zu']``), with the damping and stiffness the controller
    applied (:class:`~controllers.base.ModulationCommand`), the road as a state driven by the
    road accelerometer, the three accelerometer biases as states and a weak body-height
    anchor for the absolute velocities. Provides suspension and tire deflection and the body,
    wheel and suspension velocities.
:class:`BodyStateObserver`
    Model-free filters for the three-DOF car: band-limited integration of the body and wheel
    accelerometers for the absolute velocities, and a complementary filter of the measured
    travel and the acceleration difference for the strut's rate of extension.

Both take accelerations in g (DAQ, gravity removed) and multiply by :data:`STANDARD_GRAVITY`.
A non-finite sample (or one beyond :data:`IMPLAUSIBLE_ACCEL_G` / :data:`IMPLAUSIBLE_TRAVEL_M`)
is skipped for its cycle (the filters keep predicting), so one NaN never poisons the state.
Nothing here is random or reads a clock.

Why the road is an accelerometer-driven state (not process noise)
------------------------------------------------------------------
The road velocity ``zr'`` enters only the tire deflection's rate, ``(zu - zr)' = zu' - zr'``.
As white process noise, the filter must take ``zr'`` as unpredictable at every instant: the
tire deflection then rests on the force balance ``kt (zu - zr) = -(ms zs'' + mu zu'')`` of
two noisy, biased accelerometers, and the wheel's absolute velocity is anchored by the belief
that ``zr'`` has zero mean at every frequency (false at 1 Hz, where the road moves as much as
the body). As a state integrated from the road accelerometer, with its bias a state too, the
filter also knows ``(zu - zr)'' = zu'' - zr''``. Measured in ``tests/controllers/test_estimation.py``
(``test_road_model_choice_...``), same noise and 0.01 g bias: tire deflection rms error
0.2 % (1, 3 and 10 Hz) against 0.6-0.7 % for the white road, and body velocity error 0.6 %
against 2.8 % at 1 Hz. That is the default (``road_model="accelerometer"``).

What anchors the absolute velocities
------------------------------------
Accelerometers and travel determine every relative quantity, but a common velocity added to
body, wheel and road changes no measurement: it is unobservable. The filter therefore also
"measures" the body height ``zs = (zs - zu) + (zu - zr) + zr`` as 0 (the body returns to its
static level) with a noise set so that this anchor acts with the bandwidth
``anchor_corner_hz`` (0.05 Hz): absolute-velocity content below it is high-passed, and the
common mode wanders slowly with the integrated accelerometer noise (about 0.4 mm/s rms). The
three accelerometer biases are states (random walks), observable through the model: a bias
would need forces the travel does not show.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.linalg import matrix_balance

from controllers.base import Commands, Estimator, ModulationCommand
from controllers.checks import non_negative as _non_negative, positive as _positive

#: Standard gravity, m/s^2 per g.
STANDARD_GRAVITY = 9.80665

ROAD_MODELS = ("accelerometer", "process_noise")

#: Samples beyond these magnitudes are no measurement (a corrupted value, not a motion) and
#: are skipped like a NaN: accelerations in g, travel in m.
IMPLAUSIBLE_ACCEL_G = 1e3
IMPLAUSIBLE_TRAVEL_M = 10.0


def _check_period(period_s: float) -> float:
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period_s must be a positive finite number of seconds, got {period_s!r}")
    return float(period_s)


def _expm(matrix: np.ndarray, scale: np.ndarray | None = None) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a degree-10 Taylor polynomial.

    Parameters
    ----------
    matrix : ndarray, shape (n, n)
        The (dimensionless) matrix.
    scale : ndarray, shape (n,), optional
        Diagonal similarity ``T`` that balances the matrix (from
        :func:`scipy.linalg.matrix_balance`, computed once per model); ``exp(M) =
        T exp(T^-1 M T) T^-1``. Balancing removes the spread of units (m against m/s) that
        would otherwise force several squarings.

    Returns
    -------
    ndarray, shape (n, n)

    Notes
    -----
    The matrix exponentiated has a 1-norm of at most 0.25, so the truncation error is below
    1e-14 relative. For the small matrices here this is several times faster than
    :func:`scipy.linalg.expm`, which matters when a semi-active law changes the damping every
    cycle. Checked against scipy in ``tests/controllers/test_estimation.py``.
    """
    if scale is not None:
        matrix = matrix * scale[None, :] / scale[:, None]
    norm = float(np.abs(matrix).sum(axis=0).max())
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    scaled = matrix / 2.0 ** squarings
    result = np.eye(matrix.shape[0]) + scaled
    term = scaled
    for j in range(2, 11):
        term = term @ scaled / j
        result += term
    for _ in range(squarings):
        result = result @ result
    if scale is not None:
        result = scale[:, None] * result / scale[None, :]
    return result


def _balancing(matrix: np.ndarray) -> np.ndarray:
    """Diagonal scaling that balances ``matrix`` (powers of 2, no permutation)."""
    _, (scale, _) = matrix_balance(matrix, permute=False, separate=True)
    return scale


def _first_order_hold(a: np.ndarray, b: np.ndarray, period_s: float,
                      balance: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation of ``x' = A x + B u`` for an input linear between samples.

    Parameters
    ----------
    a : ndarray, shape (n, n)
        Continuous system matrix, 1/s.
    b : ndarray, shape (n, m)
        Continuous input matrix.
    period_s : float
        Sample period, s.
    balance : dict, optional
        Cache of the balancing scale, keyed by the period (filled on first use).

    Returns
    -------
    phi, gamma_previous, gamma_current : ndarray
        ``x[k] = phi x[k-1] + gamma_previous u[k-1] + gamma_current u[k]``.
    """
    n, m = b.shape
    # augmented state [x, u, u'] with u' constant over the period
    big = np.zeros((n + 2 * m, n + 2 * m))
    big[:n, :n] = a * period_s
    big[:n, n:n + m] = b * period_s
    big[n:n + m, n + m:] = np.eye(m) * period_s
    e = _expm(big, _cached_balancing(balance, ("hold", period_s), big))
    phi = e[:n, :n]
    gamma_hold = e[:n, n:n + m]            # integral of exp(A s) B over the period
    gamma_ramp = e[:n, n + m:] / period_s  # the part proportional to u[k] - u[k-1]
    return phi, gamma_hold - gamma_ramp, gamma_ramp


def _cached_balancing(cache: dict | None, key: tuple, matrix: np.ndarray) -> np.ndarray | None:
    if cache is None:
        return None
    if key not in cache:
        cache[key] = _balancing(matrix)
    return cache[key]


def _van_loan(a: np.ndarray, noise_psd: np.ndarray, period_s: float,
              balance: dict | None = None) -> np.ndarray:
    """Discrete process-noise covariance of ``x' = A x + w``, ``E[w w^T] = W delta(t)``.

    Parameters
    ----------
    a : ndarray, shape (n, n)
        Continuous system matrix, 1/s.
    noise_psd : ndarray, shape (n, n)
        Power spectral density ``W`` of the continuous white noise on the state derivatives.
    period_s : float
        Sample period, s.
    balance : dict, optional
        Cache of the balancing scale, keyed by the period (filled on first use).

    Returns
    -------
    ndarray, shape (n, n)
        ``integral_0^T exp(A s) W exp(A s)^T ds``, symmetrised.
    """
    n = a.shape[0]
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n] = -a * period_s
    big[:n, n:] = noise_psd * period_s
    big[n:, n:] = a.T * period_s
    e = _expm(big, _cached_balancing(balance, ("noise", period_s), big))
    phi = e[n:, n:].T
    q = phi @ e[:n, n:]
    return 0.5 * (q + q.T)


class LinearQuarterCarEstimator(Estimator):
    """Kalman filter for the two-DOF linear quarter car (section 2.1, Table 2-1).

    The filter state is ``[zs - zu, zs', zu - zr, zu', zr, zr', b_body, b_wheel, b_road]``
    (m, m/s, m, m/s, m, m/s, then m/s^2): the model's state ``x``, the road height and
    velocity, and the biases of the three accelerometers (random walks). With the damping ``b``
    and stiffness ``k`` applied over the past period::

        ms zs'' = -k (zs - zu) - b (zs' - zu')
        mu zu'' =  k (zs - zu) + b (zs' - zu') - kt (zu - zr)
        zr''    =  g road_accel_g - b_road

    Measurements each cycle: ``g body_accel_g = zs'' + b_body``,
    ``g wheel_accel_g = zu'' + b_wheel``, ``suspension_travel_m = zs - zu`` and the body-height
    anchor ``0 = zs`` (module docstring); the road accelerometer is the input of the road
    state, taken linear between samples (exact first-order-hold discretisation). The prediction
    uses ``last_commands.setpoint`` when it is a :class:`~controllers.base.ModulationCommand`
    (``damping_n_s_per_m``, ``stiffness_n_per_m``: the coefficients applied over the period
    that just ended), else the nominal values. Discretised models are cached
    (:attr:`MODEL_CACHE_SIZE`); cost per cycle on the development VM about 30 us, about 100 us
    when the coefficients change every cycle.

    With ``road_model="process_noise"`` the road states, the road bias and the anchor are
    dropped (6 states, 3 measurements) and ``zr'`` is white noise on ``(zu - zr)'``.

    Accuracy (``tests/controllers/test_estimation.py``: 1 kHz, 1e-3 g noise and 0.01 g bias on every
    accelerometer, 1e-5 m travel noise, relative rms error after 8 s): suspension deflection
    0.06-0.25 %, tire deflection 0.2 %, suspension velocity 0.2-0.6 %, wheel velocity
    0.6-1 % at 1, 3 and 10 Hz; body velocity 0.6 % at 1 Hz, 2 % at 3 Hz, 8 % at 10 Hz (where
    the isolated body moves 1/20 as fast as the road, the 0.4 mm/s common-mode wander
    dominates); a bump (5 cm): all below 0.7 %. Good band: about 0.5 Hz (velocities 2.5 %
    off) to the Nyquist frequency; at 0.2 Hz the velocities are 14 % off (the anchor's
    high-pass). No drift under bias: the errors stay flat over 60 s and the biases are learnt
    to 5e-4 g. The model must be right: on a car with (900 N s/m, 17000 N/m), the nominal
    model's tire deflection error is 26-66 % against 0.1-0.3 % with the commanded one.

    Parameters
    ----------
    body_mass_kg : float
        Sprung mass ms, kg.
    wheel_mass_kg : float
        Unsprung mass mu, kg.
    damping_n_s_per_m : float
        Nominal suspension damping bs, N s/m (used until a ModulationCommand is seen).
    stiffness_n_per_m : float
        Nominal suspension stiffness ks, N/m.
    tire_stiffness_n_per_m : float
        Tire stiffness kt, N/m.
    accel_noise_g : float
        Rms noise of one accelerometer sample (DAQ), g. Measurement noise of the body and wheel
        channels and the input noise of the road state.
    travel_noise_m : float
        Rms noise of one suspension-travel sample, m.
    model_accel_psd_m2_per_s3 : float
        Power spectral density of the unmodelled accelerations of body and wheel (forces the
        linear model does not explain, per unit mass), (m/s^2)^2/Hz = m^2/s^3.
    road_accel_psd_m2_per_s3 : float
        Spectral density of the road acceleration the road accelerometer misses (beyond its
        white noise, which ``accel_noise_g`` adds), m^2/s^3 (``road_model="accelerometer"``).
    road_velocity_psd_m2_per_s : float
        Spectral density of the white road velocity, m^2/s (``road_model="process_noise"``).
    bias_drift_psd_m2_per_s5 : float
        Spectral density of the random walk of each accelerometer bias, (m/s^2)^2/s.
    initial_bias_g : float
        Prior standard deviation of each accelerometer bias, g.
    anchor_corner_hz : float
        Bandwidth of the body-height anchor, Hz: absolute-velocity content below it is
        high-passed (``road_model="accelerometer"``).
    road_model : {"accelerometer", "process_noise"}
        How the unknown road velocity is modelled: a state driven by the road accelerometer
        (default; see the module docstring for why) or white process noise on the tire
        deflection's rate (the road accelerometer is then not used).
    """

    name = "linear_quarter_car_kf"
    #: Discretised models kept (a bang-bang or switched law reuses them).
    MODEL_CACHE_SIZE = 16
    required_measurements = ("body_accel_g", "wheel_accel_g", "suspension_travel_m",
                             "road_accel_g")
    provided_measurements = ("suspension_deflection_m", "body_velocity_mps", "tire_deflection_m",
                             "wheel_velocity_mps", "suspension_velocity_mps")

    def __init__(self, body_mass_kg: float = 315.0, wheel_mass_kg: float = 37.5,
                 damping_n_s_per_m: float = 1500.0, stiffness_n_per_m: float = 29500.0,
                 tire_stiffness_n_per_m: float = 210000.0, accel_noise_g: float = 1e-3,
                 travel_noise_m: float = 1e-5, model_accel_psd_m2_per_s3: float = 1e-5,
                 road_accel_psd_m2_per_s3: float = 1e-6,
                 road_velocity_psd_m2_per_s: float = 1e-4,
                 bias_drift_psd_m2_per_s5: float = 1e-8, initial_bias_g: float = 0.05,
                 anchor_corner_hz: float = 0.05, road_model: str = "accelerometer"):
        self.body_mass_kg = _positive("body_mass_kg", body_mass_kg)
        self.wheel_mass_kg = _positive("wheel_mass_kg", wheel_mass_kg)
        self.damping_n_s_per_m = _non_negative("damping_n_s_per_m", damping_n_s_per_m)
        self.stiffness_n_per_m = _non_negative("stiffness_n_per_m", stiffness_n_per_m)
        self.tire_stiffness_n_per_m = _positive("tire_stiffness_n_per_m", tire_stiffness_n_per_m)
        self.accel_noise_g = _positive("accel_noise_g", accel_noise_g)
        self.travel_noise_m = _positive("travel_noise_m", travel_noise_m)
        self.model_accel_psd_m2_per_s3 = _positive("model_accel_psd_m2_per_s3",
                                                   model_accel_psd_m2_per_s3)
        self.road_accel_psd_m2_per_s3 = _positive("road_accel_psd_m2_per_s3",
                                                  road_accel_psd_m2_per_s3)
        self.road_velocity_psd_m2_per_s = _positive("road_velocity_psd_m2_per_s",
                                                    road_velocity_psd_m2_per_s)
        self.bias_drift_psd_m2_per_s5 = _positive("bias_drift_psd_m2_per_s5",
                                                  bias_drift_psd_m2_per_s5)
        self.initial_bias_g = _positive("initial_bias_g", initial_bias_g)
        self.anchor_corner_hz = _positive("anchor_corner_hz", anchor_corner_hz)
        if road_model not in ROAD_MODELS:
            raise ValueError(f"road_model must be one of {ROAD_MODELS}, got {road_model!r}")
        self.road_model = road_model
        self._road_states = road_model == "accelerometer"
        # state layout: model x (0..3), [road zr, zr' (4, 5)], biases (body, wheel[, road])
        self._n = 9 if self._road_states else 6
        self._bias = (6, 7, 8) if self._road_states else (4, 5)
        # measurements: body and wheel acceleration, travel[, body height pseudo-measurement]
        self._dim_z = 4 if self._road_states else 3
        self.reset()

    # ------------------------------------------------------------------ model
    def model_matrices(self, damping_n_s_per_m: float, stiffness_n_per_m: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Continuous model of the filter for a damping and a stiffness.

        Parameters
        ----------
        damping_n_s_per_m : float
            Suspension damping, N s/m.
        stiffness_n_per_m : float
            Suspension stiffness, N/m.

        Returns
        -------
        a : ndarray, shape (n, n)
            ``state' = a state + b road_accel_mps2 + noise``, 1/s.
        b : ndarray, shape (n, 1)
            Input matrix of the road acceleration (m/s^2; zero column for the process-noise
            road model).
        noise_psd : ndarray, shape (n, n)
            Spectral density of the continuous process noise.
        h : ndarray, shape (3, n)
            Measurement matrix: body acceleration (m/s^2), wheel acceleration (m/s^2), travel (m).
        """
        n = self._n
        ms, mu, kt = self.body_mass_kg, self.wheel_mass_kg, self.tire_stiffness_n_per_m
        b, k = damping_n_s_per_m, stiffness_n_per_m
        # accelerations of body and wheel as rows over the model state [x1, x2, x3, x4]
        body = np.array([-k, -b, 0.0, b]) / ms
        wheel = np.array([k, b, -kt, -b]) / mu
        a = np.zeros((n, n))
        a[0, 1], a[0, 3] = 1.0, -1.0
        a[1, :4] = body
        a[2, 3] = 1.0
        a[3, :4] = wheel
        b_in = np.zeros((n, 1))
        q = np.zeros((n, n))
        q[1, 1] = q[3, 3] = self.model_accel_psd_m2_per_s3
        if self._road_states:
            a[2, 5] = -1.0
            a[4, 5] = 1.0
            a[5, self._bias[2]] = -1.0
            b_in[5, 0] = 1.0
            q[5, 5] = self.road_accel_psd_m2_per_s3
        else:
            q[2, 2] = self.road_velocity_psd_m2_per_s
        for i in self._bias:
            q[i, i] = self.bias_drift_psd_m2_per_s5
        h = np.zeros((self._dim_z, n))
        h[0, :4], h[0, self._bias[0]] = body, 1.0
        h[1, :4], h[1, self._bias[1]] = wheel, 1.0
        h[2, 0] = 1.0
        if self._road_states:
            h[3, [0, 2, 4]] = 1.0             # body height zs = (zs - zu) + (zu - zr) + zr
        return a, b_in, q, h

    def _discrete_model(self, damping_n_s_per_m: float, stiffness_n_per_m: float,
                        period_s: float) -> None:
        key = (damping_n_s_per_m, stiffness_n_per_m, period_s)
        if key == self._model_key:
            return
        kf = self._kf
        cached = self._models.get(key)
        if cached is None:
            a, b_in, q, h = self.model_matrices(damping_n_s_per_m, stiffness_n_per_m)
            phi, gamma_prev, gamma_now = _first_order_hold(a, b_in, period_s, self._balance)
            gamma = np.hstack([gamma_prev, gamma_now])
            # The process noise is a noise model: recomputed when the period changes or a
            # coefficient has moved by more than 5 % since it was, so that a law changing the
            # damping continuously does not pay for a second matrix exponential every cycle.
            q_key = self._noise_key
            if q_key is None or q_key[2] != period_s or any(
                    abs(new - old) > 0.05 * max(abs(old), 1.0)
                    for new, old in zip(key[:2], q_key[:2])):
                road_input_var = (self.accel_noise_g * STANDARD_GRAVITY) ** 2
                self._noise = (_van_loan(a, q, period_s, self._balance)
                               + road_input_var * (gamma @ gamma.T),
                               self._measurement_noise(period_s))
                self._noise_key = key
            cached = (phi, gamma, h) + self._noise
            if len(self._models) >= self.MODEL_CACHE_SIZE:
                self._models.pop(next(iter(self._models)))
            self._models[key] = cached
        kf.F, kf.B, kf.H, kf.Q, kf.R = cached
        self._model_key = key

    def _measurement_noise(self, period_s: float) -> np.ndarray:
        sa = (self.accel_noise_g * STANDARD_GRAVITY) ** 2
        diagonal = [sa, sa, self.travel_noise_m ** 2]
        if self._road_states:
            # The body height is "measured" as 0 (its long-run mean) with a noise chosen so
            # that the common mode of the velocities (a double integrator driven by the road
            # input noise, intensity q) is corrected with the bandwidth w = (q / r)^(1/4) of a
            # steady-state Kalman filter, r = variance * period.
            q = self.road_accel_psd_m2_per_s3 + sa * period_s
            w = 2.0 * math.pi * self.anchor_corner_hz
            diagonal.append(q / w ** 4 / period_s)
        return np.diag(diagonal)

    # ------------------------------------------------------------------ interface
    def reset(self) -> None:
        """Forget all state, as before the first update."""
        self._kf = KalmanFilter(dim_x=self._n, dim_z=self._dim_z)
        self._model_key: tuple[float, float, float] | None = None
        self._noise_key: tuple[float, float, float] | None = None
        self._balance: dict = {}
        self._models: dict = {}
        self._applied = (self.damping_n_s_per_m, self.stiffness_n_per_m)
        self._last_road_mps2: float | None = None
        self._started = False
        self._skipped_updates = 0

    @property
    def state(self) -> np.ndarray:
        """Current filter state (copy), see the class docstring for its layout and units."""
        return self._kf.x[:, 0].copy()

    @property
    def accel_bias_g(self) -> dict[str, float]:
        """Estimated accelerometer biases, g, by measurement name (the road's only when
        ``road_model="accelerometer"``)."""
        x = self._kf.x[:, 0]
        names = ("body_accel_g", "wheel_accel_g", "road_accel_g")
        return {name: float(x[i] / STANDARD_GRAVITY) for name, i in zip(names, self._bias)}

    @property
    def skipped_updates(self) -> int:
        """Number of cycles since :meth:`reset` with at least one non-finite measurement."""
        return self._skipped_updates

    @property
    def applied_coefficients(self) -> tuple[float, float]:
        """Damping (N s/m) and stiffness (N/m) the last prediction used."""
        return self._applied

    def _initialise(self, z: np.ndarray, finite: np.ndarray) -> None:
        kf = self._kf
        x = np.zeros((self._n, 1))
        if finite[2]:
            x[0, 0] = z[2]
        if finite[0] and finite[1]:
            # force balance of the whole car: kt (zu - zr) = -(ms zs'' + mu zu'')
            x[2, 0] = -(self.body_mass_kg * z[0] + self.wheel_mass_kg * z[1]) \
                / self.tire_stiffness_n_per_m
        if self._road_states:
            x[4, 0] = -x[0, 0] - x[2, 0]      # body height at its mean
        kf.x = x
        bias_var = (self.initial_bias_g * STANDARD_GRAVITY) ** 2
        p = np.full(self._n, 1e-2)            # velocities: (0.1 m/s)^2
        p[0] = p[2] = 1e-4                    # deflections: (1 cm)^2
        if self._road_states:
            p[4] = 1e-2
        p[list(self._bias)] = bias_var
        kf.P = np.diag(p)
        self._started = True

    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float],
               last_commands: Commands | None) -> dict[str, float]:
        """Predict with the applied model, correct with this cycle's finite measurements.

        Parameters
        ----------
        time_s : float
            Time since the start of the run, s (unused: the filter is time-invariant).
        period_s : float
            Control period, s (the time since the previous update).
        measurements : mapping of str to float
            ``body_accel_g``, ``wheel_accel_g``, ``road_accel_g`` (g) and
            ``suspension_travel_m`` (m). A non-finite value is skipped this cycle (the
            others still correct the prediction; a non-finite road acceleration is replaced
            by the previous sample).
        last_commands : Commands or None
            The previous cycle's commands; a ``ModulationCommand`` setpoint sets the model's
            damping and stiffness for the prediction over the past period (a non-finite or
            negative one is ignored: the previous coefficients stay); any other setpoint, or
            none, means the nominal coefficients.

        Returns
        -------
        dict of str to float
            ``suspension_deflection_m``, ``tire_deflection_m`` (m), ``body_velocity_mps``,
            ``wheel_velocity_mps``, ``suspension_velocity_mps`` (m/s).
        """
        period_s = _check_period(period_s)
        g = STANDARD_GRAVITY
        z = np.array([float(measurements["body_accel_g"]) * g,
                      float(measurements["wheel_accel_g"]) * g,
                      float(measurements["suspension_travel_m"]), 0.0][:self._dim_z])
        road_mps2 = float(measurements["road_accel_g"]) * g
        limit_mps2 = IMPLAUSIBLE_ACCEL_G * g
        finite = np.abs(z) < np.array([limit_mps2, limit_mps2, IMPLAUSIBLE_TRAVEL_M, 1.0]
                                      )[:self._dim_z]        # False for NaN too
        road_finite = abs(road_mps2) < limit_mps2
        if not (finite.all() and (road_finite or not self._road_states)):
            self._skipped_updates += 1
        if not road_finite:
            road_mps2 = self._last_road_mps2 if self._last_road_mps2 is not None else 0.0
        setpoint = last_commands.setpoint if last_commands is not None else None
        if isinstance(setpoint, ModulationCommand):
            damping, stiffness = setpoint.damping_n_s_per_m, setpoint.stiffness_n_per_m
            if math.isfinite(damping) and math.isfinite(stiffness) \
                    and damping >= 0 and stiffness >= 0:
                self._applied = (float(damping), float(stiffness))
        else:
            self._applied = (self.damping_n_s_per_m, self.stiffness_n_per_m)

        if not self._started:
            self._discrete_model(*self._applied, period_s)
            self._initialise(z, finite)
        else:
            self._discrete_model(*self._applied, period_s)
            kf = self._kf
            before = (kf.x, kf.P)
            previous = self._last_road_mps2 if self._last_road_mps2 is not None else road_mps2
            kf.predict(u=np.array([[previous], [road_mps2]]))
            rows = np.flatnonzero(finite)
            if rows.size == self._dim_z:
                kf.update(z.reshape(-1, 1))
            elif rows.size:
                kf.update(z[rows].reshape(-1, 1), R=kf.R[np.ix_(rows, rows)], H=kf.H[rows])
            if not (np.isfinite(kf.x).all() and np.isfinite(kf.P).all()):
                # finite but absurd inputs overflowed: drop this cycle entirely
                kf.x, kf.P = before
                self._skipped_updates += 1
                road_mps2 = previous
        self._last_road_mps2 = road_mps2
        x = self._kf.x[:, 0]
        return {"suspension_deflection_m": float(x[0]),
                "body_velocity_mps": float(x[1]),
                "tire_deflection_m": float(x[2]),
                "wheel_velocity_mps": float(x[3]),
                "suspension_velocity_mps": float(x[1] - x[3])}


class BodyStateObserver(Estimator):
    """Velocities of the three-DOF car from its accelerometers and the strut's travel.

    No vehicle model; three continuous linear filters, discretised exactly (first-order hold
    of the inputs) for the control period:

    * body and wheel velocity: band-limited integration of each accelerometer,
      ``v = s / (s^2 + 2 zeta w0 s + w0^2) a`` with ``w0 = 2 pi corner_hz``, ``zeta = 0.7``.
      It is ``1/s`` (an integrator) well above the corner and rejects a constant bias
      completely (zero velocity error in steady state; the bias transient decays with the
      time constant ``1 / (zeta w0)``). Vector error ``|1 - s H|`` of the velocity:
      ``sqrt(1 + (2 zeta r)^2) / sqrt((1 - r^2)^2 + (2 zeta r)^2)`` at ``r = f / corner_hz``,
      mostly a phase lead of about ``2 zeta / r`` rad: with the default 0.1 Hz corner 14 %
      (8 deg) at 1 Hz, 4.7 % at 3 Hz, 1.4 % at 10 Hz. The band where it is accurate (vector
      error below 15 %) is therefore ``f > 10 corner_hz`` (1 Hz and up by default), which
      covers the body mode where a skyhook law acts.
    * suspension velocity (rate of extension of the strut): a third-order complementary filter
      that tracks the measured travel with ``motion_ratio g (body_accel_g - wheel_accel_g)``
      as its feed-forward and the bias of that difference as a third state (error polynomial
      ``(s + wc)(s^2 + wc s + wc^2)``, ``wc = 2 pi crossover_hz``), so a constant bias costs
      nothing. Rate the feed-forward misses (the control mass's own motion, a wrong motion
      ratio) comes from the travel alone, with the error ``|s^2 (s + 2 wc) / p(s)|``, about
      ``2 (f / crossover_hz)^2`` below the crossover (8 % at 1 Hz for 5 Hz): so set
      ``motion_ratio`` to the geometry's (with ``motion_ratio = 0`` everything is "missed").
      With the right ratio and the rig's noise: 0.1-0.3 % from 1 to 10 Hz, 2 % at 0.5 Hz
      (a small signal there, travel-noise limited). The default crossover of 5 Hz is where the
      differentiated travel noise (1e-5 m) and the integrated accelerometer noise (1e-3 g)
      have equal spectra.

    Cost per cycle about 10 us. Warm-up: a bias present from the start decays with the
    integrators' time constant ``1 / (zeta w0)`` (2.3 s at 0.1 Hz): allow about 10 s.

    Parameters
    ----------
    corner_hz : float
        Corner frequency of the band-limited integration of the absolute velocities, Hz.
    crossover_hz : float
        Crossover of the suspension-velocity complementary filter, Hz.
    motion_ratio : float
        Rate of the strut's length per unit relative vertical velocity ``zs' - zu'``,
        dimensionless (about 0.76 for the rig's design geometry: ``lA H / (ls lD)`` with the
        wishbone horizontal). Use 1 where the strut is the suspension itself (two-DOF car).
    control_mass_ratio : float
        Rate of the strut's length per unit velocity of its top mount ``d'``, ``dls/dd``,
        dimensionless (0.32 at the full-scale design point; 0: the mount does not move or is not
        measured). When non-zero the observer also reads ``strut_position_m`` and
        ``strut_velocity_mps``: it filters the travel minus ``control_mass_ratio (d - d_start)``
        (whose rate the accelerometers see) and adds ``control_mass_ratio d'`` back, so a moving
        control mass does not fall into the travel-only part of the filter.
    """

    name = "body_state_observer"
    required_measurements = ("body_accel_g", "wheel_accel_g", "suspension_travel_m")
    provided_measurements = ("body_velocity_mps", "wheel_velocity_mps", "suspension_velocity_mps")

    #: Damping ratio of the band-limited integrators.
    INTEGRATOR_DAMPING_RATIO = 0.7

    def __init__(self, corner_hz: float = 0.1, crossover_hz: float = 5.0,
                 motion_ratio: float = 1.0, control_mass_ratio: float = 0.0):
        self.corner_hz = _positive("corner_hz", corner_hz)
        self.crossover_hz = _positive("crossover_hz", crossover_hz)
        if not (isinstance(motion_ratio, (int, float)) and math.isfinite(motion_ratio)):
            raise ValueError(f"motion_ratio must be a finite number, got {motion_ratio!r}")
        self.motion_ratio = float(motion_ratio)
        if not (isinstance(control_mass_ratio, (int, float)) and math.isfinite(control_mass_ratio)):
            raise ValueError(f"control_mass_ratio must be a finite number, got {control_mass_ratio!r}")
        self.control_mass_ratio = float(control_mass_ratio)
        if self.control_mass_ratio != 0.0:
            self.required_measurements = (*type(self).required_measurements,
                                          "strut_position_m", "strut_velocity_mps")
        self._a, self._b = self._continuous()
        self.reset()

    def _continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """Continuous filter ``x' = A x + B u``, ``u = [a_body, a_wheel, travel]`` (m/s^2, m).

        State: body (position-like, velocity), wheel (position-like, velocity), strut
        (travel, rate, bias of the acceleration difference).
        """
        w0 = 2.0 * math.pi * self.corner_hz
        zeta = self.INTEGRATOR_DAMPING_RATIO
        integrator = np.array([[0.0, 1.0], [-w0 * w0, -2.0 * zeta * w0]])
        wc = 2.0 * math.pi * self.crossover_hz
        # error polynomial (s + wc)(s^2 + wc s + wc^2) = s^3 + 2 wc s^2 + 2 wc^2 s + wc^3
        k1, k2, k3 = 2.0 * wc, 2.0 * wc * wc, wc ** 3
        # p' = v + k1 e, v' = r da - beta + k2 e, beta' = -k3 e, e = travel - p
        strut = np.array([[-k1, 1.0, 0.0], [-k2, 0.0, -1.0], [k3, 0.0, 0.0]])
        a = np.zeros((7, 7))
        a[0:2, 0:2] = integrator
        a[2:4, 2:4] = integrator
        a[4:7, 4:7] = strut
        b = np.zeros((7, 3))
        b[1, 0] = 1.0
        b[3, 1] = 1.0
        r = self.motion_ratio
        b[5, 0], b[5, 1] = r, -r
        b[4, 2], b[5, 2], b[6, 2] = k1, k2, -k3
        return a, b

    def reset(self) -> None:
        """Forget all state, as before the first update."""
        self._x = np.zeros(7)
        self._d_start_m: float | None = None
        self._last_d: tuple[float, float] | None = None  # the last valid (d, d'), m and m/s
        self._last_u: np.ndarray | None = None
        self._period_s: float | None = None
        self._skipped_updates = 0

    @property
    def skipped_updates(self) -> int:
        """Number of cycles since :meth:`reset` with at least one non-finite measurement."""
        return self._skipped_updates

    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float],
               last_commands: Commands | None) -> dict[str, float]:
        """Advance the filters by one period.

        Parameters
        ----------
        time_s : float
            Time since the start of the run, s (unused).
        period_s : float
            Control period, s.
        measurements : mapping of str to float
            ``body_accel_g``, ``wheel_accel_g`` (g) and ``suspension_travel_m`` (m). A
            non-finite value is replaced this cycle by its channel's previous sample (the
            travel: by the filter's own estimate extrapolated one period), so it leaves no
            lasting trace.
        last_commands : Commands or None
            Unused.

        Returns
        -------
        dict of str to float
            ``body_velocity_mps``, ``wheel_velocity_mps``, ``suspension_velocity_mps``, m/s.
        """
        period_s = _check_period(period_s)
        if period_s != self._period_s:
            phi, g_prev, g_now = _first_order_hold(self._a, self._b, period_s)
            self._phi, self._g_prev, self._g_now = phi, g_prev, g_now
            self._period_s = period_s
        g = STANDARD_GRAVITY
        u = np.array([float(measurements["body_accel_g"]) * g,
                      float(measurements["wheel_accel_g"]) * g,
                      float(measurements["suspension_travel_m"])])
        c = self.control_mass_ratio
        d_rate = 0.0
        if c != 0.0:
            d, d_rate = float(measurements["strut_position_m"]), float(measurements["strut_velocity_mps"])
            if math.isfinite(d) and math.isfinite(d_rate) and abs(d) < IMPLAUSIBLE_TRAVEL_M:
                self._last_d = (d, d_rate)
            elif self._last_d is not None:
                d, d_rate = self._last_d
            if self._last_d is None:
                d_rate = 0.0  # no valid strut position yet: no correction (d taken as at its start)
            else:
                if self._d_start_m is None:
                    self._d_start_m = d  # the first valid position is the reference
                u[2] -= c * (d - self._d_start_m)
        limit_mps2 = IMPLAUSIBLE_ACCEL_G * g
        bad = ~(np.abs(u) < np.array([limit_mps2, limit_mps2, IMPLAUSIBLE_TRAVEL_M]))
        if self._last_u is None:
            if bad.any():
                self._skipped_updates += 1
                u = np.where(bad, 0.0, u)
            # start on the measured travel; every velocity and bias at zero (no assumption on
            # the motion at start: a bias then decays with the integrators' time constant)
            self._x[:] = 0.0
            self._x[4] = u[2]
            self._last_u = u
        else:
            if bad.any():
                self._skipped_updates += 1
                u = np.where(bad, self._last_u, u)
                if bad[2]:
                    # the strut filter's travel estimate, extrapolated, stands in for it
                    u[2] = self._x[4] + self._x[5] * period_s
            self._x = self._phi @ self._x + self._g_prev @ self._last_u + self._g_now @ u
            self._last_u = u
        x = self._x
        return {"body_velocity_mps": float(x[1]),
                "wheel_velocity_mps": float(x[3]),
                "suspension_velocity_mps": float(x[5]) + c * d_rate}
