"""The simulated wet-clutch test bench: :class:`SimulatedBench` and :func:`make_bench`.

The bench turns a command (valve current, or a pressure target for an inner pressure loop)
into an :class:`~plant.interface.Engagement`: sensor signals at 1 kHz and the simulator's
ground truth. Physics: :mod:`plant.kernel`; parameters: :class:`~plant.config.BenchConfig`.
"""

from __future__ import annotations

import copy
import inspect
import logging
import math
from typing import Any

import numpy as np

from plant import kernel as K
from plant.config import BenchConfig, check_seed
from plant.interface import COMMAND_KINDS, Engagement, Measurement, PressureLoop, Truth
from plant.physics import kernel_parameters

log = logging.getLogger("plant")

PRESSURE_COMMAND_MAX_BAR = 20.0
"""Largest pressure command accepted with ``kind="pressure"`` (the clutch range), bar."""

MAX_ENGAGEMENT_S = 600.0
"""Longest engagement simulated, s: an engagement lasts 1-2 s, the closed-loop valve tests
(``clutch-ilc valve``) a few minutes; ten minutes is a few hundred MB of records."""

VALVE_TEST_MAX_S = 3600.0
"""Longest valve-only test (:meth:`SimulatedBench.engage_valve`), s: the slow triangles of
the full characterisation last minutes."""

PRESSURE_SENSOR_RANGE_BAR = (0.0, 25.0)
"""Measuring range of the pressure transducer, bar."""

MAX_COMPILED_RESUMES = 50
"""After this many samples of one engagement at which a compiled pressure loop held (each
taken by its ``step()``, then the compiled run resumed), the rest runs in Python."""


class SimulatedBench:
    """A physics-based wet-clutch test bench implementing :class:`plant.interface.Bench`.

    Parameters
    ----------
    config : BenchConfig
        Plant parameters (SI inside).
    pressure_loop : PressureLoop, optional
        Inner pressure controller run at every sensor sample for ``kind="pressure"``.
    seed : int
        Seed of the sensor noise. Each engagement draws fresh noise from the bench's
        generator, so a new bench with the same seed and the same commands reproduces the
        same traces exactly.

    Notes
    -----
    Every engagement starts from the disengaged state: no pressure, piston on its stop,
    hub and load at rest, input drum at ``config.input_speed_rad_s`` (a governed input in
    equilibrium with the open clutch's drag). The speed sensors run before t = 0, so the
    spinning drum reads its speed from the first sample (an encoder at once, a tooth wheel
    too); a shaft starting from rest reads zero until its sensor has seen two edges.
    :meth:`get_state` / :meth:`set_state` save and restore the noise generator.
    """

    def __init__(self, config: BenchConfig, *, pressure_loop: PressureLoop | None = None,
                 seed: int = 0) -> None:
        if not isinstance(config, BenchConfig):
            raise ValueError(f"config must be a BenchConfig, got {type(config).__name__}")
        if pressure_loop is not None and not isinstance(pressure_loop, PressureLoop):
            raise ValueError("pressure_loop must have reset() and step(target_bar, "
                             "measured_bar, dt_s) -> current_a")
        seed = check_seed(seed)
        self.config = config
        self.sample_time = config.sample_time_s
        self.pressure_loop = pressure_loop
        self.seed = seed
        self.command_range: dict[str, tuple[float, float]] = {
            "current": (0.0, float(config.valve_current_max_a)),
            "pressure": (0.0, PRESSURE_COMMAND_MAX_BAR)}
        """The commands :meth:`engage` accepts, per kind, in command units (a current of
        0..``valve_current_max_a`` A, a pressure target of 0..20 bar); a campaign checks
        its controller against it (:func:`plant.interface.declared_command_range`)."""
        self._rng = np.random.default_rng(seed)
        self._params = kernel_parameters(config)
        self._hydraulics: np.ndarray | None = None  # parameters of engage_valve, when used
        self._hook_refusals: set[str] = set()  # why a loop's compiled step was not used
        # the encoders' line-position errors are a property of the hardware: fixed per bench
        lines = np.random.default_rng([seed, 7]).standard_normal((2, config.encoder_counts_per_rev))
        self._lines_in, self._lines_out = lines * config.encoder_line_error_counts
        # so are the tooth wheels' edge errors (in pitches)
        teeth = np.random.default_rng([seed, 11]).standard_normal((2, config.tooth_wheel_teeth))
        self._teeth_in, self._teeth_out = teeth * config.tooth_wheel_edge_error_pitches
        self._mux = np.asarray(config.friction_mu_slip_speed_rad_s, dtype=float)
        self._muy = np.asarray(config.friction_mu, dtype=float)

    # ------------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """The bench's mutable state, a JSON-serialisable dict (see :meth:`set_state`).

        Only the sensor-noise generator changes between engagements; its numpy bit
        generator state is returned under ``"noise_rng"`` (plain ints and strings).
        """
        return {"noise_rng": copy.deepcopy(self._rng.bit_generator.state)}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (also after a JSON round trip).

        The next engagement then draws exactly the noise it would have drawn. A bare numpy
        bit generator state (a dict with ``"bit_generator"``) is accepted too.

        Raises
        ------
        ValueError
            If ``state`` is not such a dict or is for another bit generator.
        """
        if not isinstance(state, dict):
            raise ValueError(f"state must be a dict from get_state(), got {type(state).__name__}")
        rng_state = state.get("noise_rng", state if "bit_generator" in state else None)
        if not isinstance(rng_state, dict):
            raise ValueError("state has no 'noise_rng' entry (use the dict of get_state())")
        name = type(self._rng.bit_generator).__name__
        if rng_state.get("bit_generator") != name:
            raise ValueError(f"state is for bit generator {rng_state.get('bit_generator')!r}, "
                             f"this bench uses {name}")
        try:
            self._rng.bit_generator.state = copy.deepcopy(rng_state)
        except (TypeError, ValueError, KeyError) as exc:
            raise ValueError(f"invalid noise_rng state: {exc}") from None

    # ------------------------------------------------------------------------------
    def engage(self, command: np.ndarray, command_sample_time: float, *,
               kind: str = "current") -> Engagement:
        """Run one engagement from the disengaged state (see :class:`~plant.interface.Bench`).

        Parameters
        ----------
        command : array_like
            Valve current in A (``kind="current"``, within 0..valve_current_max_a) or
            clutch pressure target in bar (``kind="pressure"``, within 0..20 bar), one
            value per ``command_sample_time`` (zero-order hold). The engagement lasts
            ``len(command) * command_sample_time``.
        command_sample_time : float
            Sample time of the command, s; at least the bench's sample time.
        kind : {"current", "pressure"}

        Raises
        ------
        ValueError
            For an unknown ``kind``, a NaN, complex, 2-D or out-of-range command, one longer
            than :data:`MAX_ENGAGEMENT_S`, a bad sample time, ``kind="pressure"`` without a
            pressure loop, or a pressure loop whose ``step`` returns no number.
        """
        cmd, n, command_sample_time = self._check_command(command, command_sample_time, kind)
        target = self._on_grid(cmd, n, command_sample_time)
        state = K.initial_state(self._params)
        out = np.empty((n, K.N_OUT))
        rng = self._rng
        p_noise = rng.standard_normal(n) * self.config.pressure_noise_bar
        n_sub = self.config.substeps_per_sample
        if kind == "current":
            K.run(state, self._params, self._mux, self._muy, target, n_sub, out)
            p_meas = self._pressure_sensor(out[:, K.O_PSENS], p_noise)
        else:
            p_meas = np.empty(n)
            self._run_pressure_loop(target, p_noise, state, out, p_meas)
        return self._engagement(cmd, command_sample_time, kind, state, out, p_meas)

    def _run_pressure_loop(self, target: np.ndarray, p_noise: np.ndarray, state: np.ndarray,
                           out: np.ndarray, p_meas: np.ndarray) -> None:
        """The samples of a pressure-commanded engagement: sensor, inner loop, plant.

        ``target`` (bar) and ``p_noise`` (bar) on the bench's grid; ``state`` (the kernel's)
        advanced, ``out`` recorded and ``p_meas`` (bar) filled in place. With a valid
        compiled step of the loop (:meth:`_compiled_step`) the samples run in one compiled
        call (:func:`plant.kernel.pressure_loop_kernel`); a sample at which the loop must hold
        (a non-finite input or result), and every sample of a loop without one, goes through
        ``loop.step()`` here. Both give the same engagement, bit for bit.
        """
        loop = self.pressure_loop
        loop.reset()
        n = target.size
        ts = self.sample_time
        cfg = self.config
        i_max = cfg.valve_current_max_a
        n_sub = cfg.substeps_per_sample
        params, mux, muy = self._params, self._mux, self._muy
        targets, noise = target.tolist(), p_noise.tolist()
        sensor = self._pressure_sample
        current = 0.0
        bad_returns = 0
        resumes = 0
        K.record(state, out[0])
        start = 0
        while start < n:
            stop = n
            hook = self._compiled_step(loop, ts) if resumes <= MAX_COMPILED_RESUMES else None
            if hook is not None:
                resumes += 1
                start, current = K.pressure_loop_kernel()(
                    state, params, mux, muy, n_sub, out, target, p_noise,
                    float(cfg.pressure_resolution_bar), *map(float, PRESSURE_SENSOR_RANGE_BAR),
                    float(i_max), *hook, float(ts), start, float(current), p_meas)
                if start >= n:
                    break
                stop = start + 1  # the loop holds at this sample: its step() counts and logs
            for k in range(start, stop):
                p_k = sensor(float(out[k, K.O_PSENS]), noise[k])
                p_meas[k] = p_k
                raw = loop.step(targets[k], p_k, ts)
                try:
                    if isinstance(raw, str | bytes | bool | np.bool_):
                        raise TypeError  # float("0.5") and float(True) would pass
                    c = float(raw)
                except (TypeError, ValueError):
                    raise ValueError(f"the pressure loop {type(loop).__name__}.step returned "
                                     f"{raw!r} at t={k * ts:.3f} s: not a current in A"
                                     ) from None
                if not math.isfinite(c):
                    bad_returns += 1
                    if bad_returns == 1:  # once per engagement, not 1000 lines a second
                        log.warning("pressure loop returned %r at t=%.3f s; holding %.3f A "
                                    "(and at every later such sample of this engagement)",
                                    c, k * ts, current)
                else:
                    current = min(max(c, 0.0), i_max)
                if k + 1 < n:  # the state at the next sample instant, recorded
                    K.advance_and_record(state, params, mux, muy, current, n_sub, out[k + 1])
                else:
                    K.advance_sample(state, params, mux, muy, current, n_sub)
            start = stop

    def _compiled_step(self, loop: PressureLoop, dt_s: float) -> tuple | None:
        """The arguments of the loop's compiled step for :func:`plant.kernel.pressure_loop_kernel`
        (``step, state, params, aux, current_max_a, held``), or None for the Python loop.

        None where the loop's class does not define ``compiled_step`` (a wrapper forwarding
        attributes does not count: it may have a ``step`` of its own), where it returns None,
        and where what it returns breaks the contract of :class:`plant.interface.PressureLoop`
        (logged once per bench and reason).
        """
        if inspect.getattr_static(type(loop), "compiled_step", None) is None:
            return None
        try:
            hook = loop.compiled_step(dt_s)  # type: ignore[attr-defined]
            if hook is None:
                return None
            fn, st, prm, held = hook.function, hook.state, hook.params, hook.held
            if any(isinstance(v, str | bytes | bool | np.bool_)
                   for v in (hook.aux, hook.current_max_a)):
                raise TypeError("aux and current_max_a must be numbers, not text or bool")
            aux, i_max = float(hook.aux), float(hook.current_max_a)
        except Exception as exc:  # noqa: BLE001 - the loop's own code
            return self._refuse_hook(loop, f"compiled_step raised {type(exc).__name__}: {exc}")
        for name, a in (("state", st), ("params", prm), ("held", held)):
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1
                    and a.flags.c_contiguous and a.flags.writeable):
                return self._refuse_hook(loop, f"its {name} is not a writeable 1-D C-contiguous "
                                               f"float64 array")
        if held.size != 1 or not math.isfinite(held[0]):
            return self._refuse_hook(loop, "its held is not one finite current")
        if not (math.isfinite(i_max) and i_max > 0.0):
            return self._refuse_hook(loop, f"its current_max_a is {i_max!r}")
        if not K.loop_step_compiles(fn):
            return self._refuse_hook(loop, "its function is not a numba function of the "
                                           "signature plant.kernel.LOOP_STEP_SIGNATURE")
        return fn, st, prm, aux, i_max, held

    def _refuse_hook(self, loop: PressureLoop, why: str) -> None:
        if why not in self._hook_refusals:
            self._hook_refusals.add(why)
            log.warning("pressure loop %s: compiled step not used (%s); running its step() "
                        "in Python", type(loop).__name__, why)
        return None

    def engage_valve(self, command: np.ndarray, command_sample_time: float) -> Engagement:
        """A current-commanded engagement of which only the valve side is simulated.

        The valve, the line and the clutch piston are integrated as by :meth:`engage`
        (:func:`plant.kernel.run_hydraulics`); the driveline and the speed sensors are not.
        The measured current and pressure are bit for bit those :meth:`engage` with
        ``kind="current"`` would return, and the noise generator is left where it would
        leave it (the same draws, in the same order), so the two can be mixed freely. For
        the quasi-static valve tests of :mod:`identification.hysteresis`, which read
        nothing else; about 1.5 times faster than :meth:`engage` and with none of its
        per-sample speed-sensor work.

        Parameters
        ----------
        command : array_like
            Valve current, A (within 0..valve_current_max_a), one value per
            ``command_sample_time`` (zero-order hold).
        command_sample_time : float
            Sample time of the command, s; at least the bench's sample time.

        Returns
        -------
        Engagement
            ``kind="current"``; ``measurement.speed_in_rad_s`` and ``speed_out_rad_s`` are
            NaN (not simulated); ``truth`` is None; ``info["valve_only"]`` is True.

        Raises
        ------
        ValueError
            As :meth:`engage` for a bad command or sample time.
        """
        cmd, n, command_sample_time = self._check_command(
            command, command_sample_time, "current", max_s=VALVE_TEST_MAX_S)
        ts = self.sample_time
        target = self._on_grid(cmd, n, command_sample_time)
        if self._hydraulics is None:
            self._hydraulics = K.hydraulics_parameters(self._params)
        state = K.initial_state(self._params)
        current_true = np.empty(n)
        sensor = np.empty(n)
        cfg = self.config
        rng = self._rng
        p_noise = rng.standard_normal(n) * cfg.pressure_noise_bar
        K.run_hydraulics(state, self._hydraulics, self._mux, self._muy, target,
                         cfg.substeps_per_sample, current_true, sensor)
        p_meas = self._pressure_sensor(sensor, p_noise)
        self._sensor_phases()  # not used, drawn: the noise stream stays that of engage()
        current, temp = self._current_and_temperature(current_true)
        nan = np.full(n, np.nan)
        meas = Measurement(t=np.arange(n) * ts, current_a=current, pressure_bar=p_meas,
                           speed_in_rad_s=nan, speed_out_rad_s=nan.copy(), temperature_c=temp)
        return Engagement(command=cmd, command_sample_time_s=float(command_sample_time),
                          kind="current", measurement=meas, truth=None,
                          info={"config": cfg, "seed": self.seed, "valve_only": True})

    # ------------------------------------------------------------------------------
    def _check_command(self, command, command_sample_time, kind, max_s: float = MAX_ENGAGEMENT_S
                       ) -> tuple[np.ndarray, int, float]:
        """The command as a float array, its length on the bench's grid and its sample time
        (s); ValueError for anything :meth:`engage` refuses."""
        if kind not in COMMAND_KINDS:
            raise ValueError(f"kind must be one of {COMMAND_KINDS}, got {kind!r}")
        if isinstance(command_sample_time, bool | str | bytes):
            raise ValueError(
                f"command_sample_time must be a number, got {command_sample_time!r}")
        try:
            ts_cmd = float(command_sample_time)
        except (TypeError, ValueError):
            raise ValueError(
                f"command_sample_time must be a number, got {command_sample_time!r}") from None
        if not math.isfinite(ts_cmd) or ts_cmd < self.sample_time * (1 - 1e-9):
            raise ValueError(f"command_sample_time must be >= the bench sample time "
                             f"{self.sample_time} s, got {command_sample_time!r}")
        raw = np.asarray(command)
        if raw.dtype.kind not in "biuf" or sum(d > 1 for d in raw.shape) > 1:
            raise ValueError(f"command must be one column of real numbers, got "
                             f"{raw.dtype} data of shape {raw.shape}")
        cmd = raw.astype(float).ravel()
        if cmd.size == 0:
            raise ValueError("command is empty")
        if cmd.size * ts_cmd > max_s:
            raise ValueError(f"the command lasts {cmd.size * ts_cmd:g} s, more than "
                             f"{max_s:g} s")
        if not np.all(np.isfinite(cmd)):
            raise ValueError(f"command contains NaN or inf (first at index "
                             f"{int(np.flatnonzero(~np.isfinite(cmd))[0])})")
        if kind == "current":
            hi, unit = self.config.valve_current_max_a, "A"
        else:
            if self.pressure_loop is None:
                raise ValueError("kind='pressure' needs a bench made with pressure_loop=...")
            hi, unit = PRESSURE_COMMAND_MAX_BAR, "bar"
        if cmd.min() < 0.0 or cmd.max() > hi + 1e-12:
            bad = cmd[(cmd < 0.0) | (cmd > hi + 1e-12)][0]
            raise ValueError(f"command out of range: {bad!r} {unit} not within 0..{hi} {unit}")
        n = int(round(cmd.size * ts_cmd / self.sample_time))
        return cmd, max(n, 1), ts_cmd

    def _pressure_sample(self, p_pa: float, noise_bar: float) -> float:
        """:meth:`_pressure_sensor` of one sample in Python floats, bit for bit (the
        sign of a zero included); the 1 kHz pressure loop calls it every sample."""
        res = self.config.pressure_resolution_bar
        p = p_pa * 1e-5 + noise_bar
        if res > 0:
            q = p / res
            if not math.isfinite(q):
                return float(self._pressure_sensor(np.array([p_pa]), np.array([noise_bar]))[0])
            k = float(round(q))
            p = (k if k != 0.0 else math.copysign(0.0, q)) * res
        lo, hi = PRESSURE_SENSOR_RANGE_BAR
        return lo if p < lo else (hi if p > hi else p)

    def _pressure_sensor(self, p_pa: np.ndarray, noise_bar: np.ndarray) -> np.ndarray:
        res = self.config.pressure_resolution_bar
        p = p_pa * 1e-5 + noise_bar
        if res > 0:
            p = np.round(p / res) * res
        return np.clip(p, *PRESSURE_SENSOR_RANGE_BAR)

    def _on_grid(self, cmd: np.ndarray, n: int, command_sample_time: float) -> np.ndarray:
        """The command held (zero-order) on the bench's ``n`` samples."""
        idx = np.minimum((np.arange(n) * self.sample_time / command_sample_time
                          + 1e-9).astype(int), cmd.size - 1)
        return cmd[idx]

    def _sensor_phases(self) -> np.ndarray:
        """Random zero phases of the input and the output speed sensor, as fractions of one
        encoder count or one wheel turn; drawn in this order by every engagement."""
        return self._rng.uniform(0.0, 1.0, 2)

    def _current_and_temperature(self, current_true_a: np.ndarray
                                 ) -> tuple[np.ndarray, np.ndarray]:
        """Measured current (A) and oil temperature (C): the true ones plus sensor noise."""
        cfg, rng, n = self.config, self._rng, current_true_a.size
        current = current_true_a + rng.standard_normal(n) * cfg.current_noise_a
        temp = cfg.temperature_c + rng.standard_normal(n) * cfg.temperature_noise_c
        return current, temp

    def _encoder_speed(self, theta: np.ndarray, theta_before: np.ndarray,
                       line_errors: np.ndarray, phase: float) -> np.ndarray:
        """Speed of an incremental encoder by the M/T method.

        At each sample the edges of the last ``speed_window_s`` are counted (M) and the
        time between the first and the last of them is measured on the capture timer (T):
        speed = (M - 1) counts / T. The lines sit at their nominal angles plus a fixed
        random error (``line_errors``, in counts; the same for every engagement of this
        bench), edge times are quantised to the timer period, and with fewer than two edges
        in the window the shaft reads as standing. The counter's zero is at ``phase``
        counts (0..1, random).
        """
        cfg = self.config
        dtheta = 2.0 * np.pi / cfg.encoder_counts_per_rev
        w = max(int(round(cfg.speed_window_s / self.sample_time)), 1)
        th = np.maximum.accumulate(np.concatenate([theta_before, theta])) + phase * dtheta
        return K.encoder_mt(th, theta_before.size, self.sample_time, dtheta, w, line_errors,
                            1.0 / cfg.encoder_timer_hz)

    def _tooth_wheel_speed(self, theta: np.ndarray, theta_before: np.ndarray,
                           edge_errors: np.ndarray, phase: float) -> np.ndarray:
        """Speed of a tooth wheel by period timing.

        Speed = tooth pitch / time between the last two edges, captured on the timer of
        ``tooth_wheel_timer_hz`` and held until the next edge; zero until two edges have
        passed, and again once no edge has come for one pitch at
        ``tooth_wheel_min_speed_rad_s``. The edges sit at their nominal angles plus a fixed
        random error per tooth (``edge_errors``, in pitches; the same for every engagement
        of this bench); the wheel's angle at t = 0 is ``phase`` turns (0..1, random).
        """
        cfg = self.config
        pitch = 2.0 * np.pi / cfg.tooth_wheel_teeth
        th = (np.maximum.accumulate(np.concatenate([theta_before, theta]))
              + phase * (2.0 * np.pi))
        return K.tooth_wheel_period(th, theta_before.size, self.sample_time, pitch, edge_errors,
                                    1.0 / cfg.tooth_wheel_timer_hz,
                                    pitch / cfg.tooth_wheel_min_speed_rad_s)

    def _speeds(self, out: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measured input (drum) and output (hub) speeds; both sensors run before t = 0."""
        cfg = self.config
        ts = self.sample_time
        w_in = cfg.input_speed_rad_s
        phase_in, phase_out = self._sensor_phases()
        if cfg.speed_sensor == "encoder":
            w = max(int(round(cfg.speed_window_s / ts)), 1)
            t_before = -np.arange(w + 1, 0, -1) * ts
            speed_in = self._encoder_speed(out[:, K.O_THIN], w_in * t_before, self._lines_in,
                                           phase_in)
            speed_out = self._encoder_speed(out[:, K.O_THOUT], np.zeros(w + 1),
                                            self._lines_out, phase_out)
            return speed_in, speed_out
        # enough history for two drum edges and the timeout
        pitch = 2.0 * np.pi / cfg.tooth_wheel_teeth
        span = max(pitch / cfg.tooth_wheel_min_speed_rad_s, 3.0 * pitch / w_in)
        t_before = -np.arange(int(math.ceil(span / ts)) + 2, 0, -1) * ts
        speed_in = self._tooth_wheel_speed(out[:, K.O_THIN], w_in * t_before, self._teeth_in,
                                           phase_in)
        speed_out = self._tooth_wheel_speed(out[:, K.O_THOUT], np.zeros(t_before.size),
                                            self._teeth_out, phase_out)
        return speed_in, speed_out

    def _engagement(self, cmd, ts_cmd, kind, state, out, p_meas) -> Engagement:
        cfg = self.config
        n = out.shape[0]
        ts = self.sample_time
        t = np.arange(n) * ts
        w_in = cfg.input_speed_rad_s
        speed_in, speed_out = self._speeds(out)
        current, temp = self._current_and_temperature(out[:, K.O_I])
        meas = Measurement(t=t, current_a=current, pressure_bar=p_meas,
                           speed_in_rad_s=speed_in, speed_out_rad_s=speed_out,
                           temperature_c=temp)
        w_out = out[:, K.O_WOUT]
        if self._params[K.P_GENERAL] > 0.5:
            w_drum, w_hub = out[:, K.O_WIN].copy(), out[:, K.O_WHUB].copy()
            shaft, t_input = out[:, K.O_TSHAFT].copy(), out[:, K.O_TIN].copy()
        else:  # rigid shaft, held drum: the hub turns with the load
            w_drum, w_hub = np.full(n, w_in), w_out.copy()
            shaft = (cfg.load_torque_nm + cfg.load_damping_nms_per_rad * w_out
                     + cfg.inertia_kgm2 * out[:, K.O_ALPHA])
            t_input = out[:, K.O_TORQUE].copy()
        tc = state[K.S_TCONTACT]
        tl = state[K.S_TLOCK]
        truth = Truth(
            t=t, pressure_bar=out[:, K.O_PV] * 1e-5, chamber_pressure_bar=out[:, K.O_PC] * 1e-5,
            piston_position_m=out[:, K.O_Z], torque_nm=out[:, K.O_TORQUE],
            slip=(w_drum - w_hub) / w_drum, speed_out_rad_s=w_out.copy(),
            accel_out_rad_s2=out[:, K.O_ALPHA], normal_force_n=out[:, K.O_FN],
            contact_time_s=float(tc) if tc < n * ts else math.nan,
            lockup_time_s=float(tl) if tl < n * ts else math.nan,
            speed_in_rad_s=w_drum, speed_hub_rad_s=w_hub, shaft_torque_nm=shaft,
            input_torque_nm=t_input)
        info = {"config": cfg, "seed": self.seed, "spool_position_m": out[:, K.O_X]}
        return Engagement(command=cmd, command_sample_time_s=float(ts_cmd), kind=kind,
                          measurement=meas, truth=truth, info=info)


def make_bench(config: BenchConfig | None = None, *, pressure_loop: PressureLoop | None = None,
               seed: int = 0, **overrides) -> SimulatedBench:
    """Make a simulated bench; keyword overrides replace fields of the configuration.

    Parameters
    ----------
    config : BenchConfig, optional
        Base configuration (default: :class:`BenchConfig` defaults).
    pressure_loop : PressureLoop, optional
        Inner pressure loop for ``kind="pressure"`` engagements.
    seed : int
        Seed of the sensor noise.
    **overrides
        Any :class:`BenchConfig` field, e.g. ``temperature_c=70.0, inertia_kgm2=28.6``.

    Examples
    --------
    >>> bench = make_bench(temperature_c=40.0, inertia_kgm2=8.4, seed=0)
    """
    base = config if config is not None else BenchConfig()
    if not isinstance(base, BenchConfig):
        raise ValueError(f"config must be a BenchConfig, got {type(base).__name__}")
    cfg = base.replace(**overrides) if overrides else base
    return SimulatedBench(cfg, pressure_loop=pressure_loop, seed=seed)
