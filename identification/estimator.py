"""Batch recursive output-error estimation (core paper, section IV).

After every engagement the high level re-estimates each of its three models (filling-phase
pressure, slip-phase pressure, slip) from that engagement's batch of data, starting from and
weighted toward the previous model. :class:`BatchRecursiveOE` does this for one model.

Algorithm
---------
Parameters ``theta = [b_0 .. b_{nb-1}, f_1 .. f_nf (, offset)]``. The estimator carries, from
batch to batch, the estimate ``theta_{j-1}`` and its information matrix ``R_{j-1} = P_{j-1}^{-1}``
(``P`` is the parameter covariance divided by the noise variance, as in recursive least
squares). For batch ``j`` with data ``(u, y)`` it minimises

.. math::

    V_j(\\theta) = (\\theta - \\theta_{j-1})^T \\bar R\\, (\\theta - \\theta_{j-1})
                 + \\sum_k \\bigl(y(k) - \\hat y(k, \\theta)\\bigr)^2,
    \\qquad \\bar R = \\lambda R_{j-1} + (1 - \\lambda) R_0,

where ``yhat(k, theta)`` is the free-run (output-error) simulation of the batch and ``lambda``
the forgetting factor (per batch). It does so with several passes over the batch ("many
consecutive parameter updates per batch"). Each pass

1. simulates the model at the current iterate ``theta_i``, giving ``yhat`` and the residuals;
2. builds the filtered regressors of the recursive prediction-error method for OE models,
   ``psi(k) = phi(k) / F_i(q)`` with ``phi(k) = [u(k-nk) .. u(k-nk-nb+1), -yhat(k-1) ..
   -yhat(k-nf)]`` (deviations; ``psi = -d eps / d theta``; the derivative with respect to an
   estimated offset is added as one more column);
3. computes the parameter update that one sweep of the recursive least-squares recursion
   ``P <- P - P psi psi^T P / (1 + psi^T P psi)``, ``theta <- theta + P psi eps``, started from
   ``(theta_{j-1}, Rbar^{-1})`` over the batch linearised at ``theta_i``, would give. The
   sweep is evaluated in closed square-root form (one SVD of ``[Psi; chol(Rbar)]``), which is
   exact and far cheaper than looping over the samples;
4. projects a step that would put a pole of ``F`` outside ``stability_radius`` back inside
   (poles reflected / pulled onto the radius) and accepts it only if ``V_j`` decreases;
   otherwise it damps the step (Levenberg-Marquardt) and retries.

This is a (Levenberg-Marquardt damped) Gauss-Newton iteration on ``V_j``: with noise-free
data from a model of the right structure it converges to the true parameters; with one batch
and a weak prior it converges to the batch nonlinear least-squares OE fit (a local minimum of
it: the OE cost is not convex, which is why the first batch tries several least-squares
starts and later batches start from the previous model). The new information matrix is
``R_j = Rbar + sum psi psi^T`` at the final estimate. ``lambda = 1`` keeps all past batches;
``lambda < 1`` forgets them geometrically (memory about ``1 / (1 - lambda)`` batches), and the
``(1 - lambda) R_0`` term stops the covariance from winding up in directions the data do not
excite.

Why not pseudo-linear regression
--------------------------------
The pseudo-linear regression (``psi = phi``, unfiltered) converges only if ``1/F(q) - 1/2`` is
strictly positive real. For the clutch models, whose poles are all near ``z = 1``,
``F(-1) = prod(1 + p_i)`` is about ``2^nf``, so ``Re 1/F`` drops well below 1/2 at high
frequency and the condition fails; the filtered regressors are the true gradient and need no
such condition.

Guarantees
----------
* The returned ``F`` always has all poles within ``stability_radius``: every step is checked,
  an unstable initial model or ARX start is projected (poles reflected / pulled inside) and
  the reason is logged on the ``"identification"`` logger.
* ``V_j`` never increases, so the batch fit never gets worse than the previous model's; a
  candidate that would still fit worse (or is not finite) is refused and the previous model is
  kept, with the reason in :attr:`BatchRecursiveOE.last_report`.
* User mistakes (NaN/inf, lengths that differ, too short a batch, wrong ``y_past`` /
  ``u_past`` shapes) raise ``ValueError``; a batch that carries no information (constant
  input, constant output) is refused with a logged warning and ``accepted=False``.

Implementation
--------------
The passes run on short batches thousands of times per campaign, so their cost is call
overhead. The free-run simulations, the filtered regressors, the column scaling, the damped
weights and the stability test of every candidate are compiled kernels
(:mod:`identification._kernels`, numba) that do exactly the floating-point operations of
the numpy / scipy code they replace, in the same order: the estimates are the same to the
last bit. The matrix and dot products, the SVD and the eigenvalues of a pole projection
stay in numpy (their summation order belongs to the BLAS / LAPACK build).

Checkpoints
-----------
:meth:`BatchRecursiveOE.state_dict` returns a JSON-safe dict (schema 1) from which
:meth:`BatchRecursiveOE.from_state_dict` rebuilds an estimator that continues bit-identically
(no pickle; the history of reports is not saved). :meth:`BatchRecursiveOE.snapshot` /
:meth:`BatchRecursiveOE.restore` do the same in memory, cheaply, to revert to the last good
models. They are implemented in :mod:`identification.estimator_state`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import numpy as np
from scipy import linalg, signal

from . import _kernels, estimator_state
from .oe_model import (
    MAX_DELAY,
    MAX_ORDER,
    POLE_MARGIN,
    ArrayLike,
    OutputErrorModel,
    _as_1d_finite,
    _past,
    finite_real,
    integer_in,
    nrmse_fit,
    poles_within,
    stabilized_f,
)
from .report import UpdateReport

__all__ = ["BatchRecursiveOE", "UpdateReport"]

logger = logging.getLogger("identification")

#: ARX + Steiglitz-McBride iterations used to start the first batch without a model
_START_ITERATIONS = 10
#: damping increases tried per pass before the passes stop
_MAX_DAMPING_TRIES = 20
#: Levenberg-Marquardt damping (relative to unit-scaled columns) regarded as Gauss-Newton
_MU_GAUSS_NEWTON = 1e-6

OffsetMode = Literal["fixed", "input", "output"]
#: ``offset_mode`` of the compiled kernels for each offset setting
_OFFSET_MODES = {"fixed": _kernels.OFFSET_FIXED, "input": _kernels.OFFSET_INPUT,
                 "output": _kernels.OFFSET_OUTPUT}
#: smallest positive normal float (an np.float64, as in the passes' arithmetic)
_TINY = np.finfo(float).tiny
#: most parameters for which the damped weights are computed compiled (numpy sums more
#: terms pairwise)
_KERNEL_MAX_PARAMS = 7


class BatchRecursiveOE:
    """Batch recursive output-error estimator of ``F(q)(y - y0) = B(q)(u(k-nk) - u0)``.

    The analogue of MATLAB's ``recursiveOE`` fed a whole batch per call, with several
    parameter updates per batch; see the module docstring for the algorithm.

    Parameters
    ----------
    nb, nf, nk : int
        Model structure (as MATLAB's ``oe(data, [nb nf nk])``): ``nb >= 1`` numerator
        coefficients, ``nf >= 0`` denominator coefficients, ``nk >= 0`` samples of delay.
    sample_time_s : float, default 1.0
        Sample time of the data, s (stored in the models).
    initial_model : OutputErrorModel, optional
        Model to start from (its structure must match). Without it the first batch is
        initialised by a least-squares ARX fit (projected to stability).
    forgetting : float, default 0.9
        Forgetting factor per batch, ``0 < forgetting <= 1``: the information of the previous
        batches is multiplied by it before a new batch is used (1: remember everything).
        Within a batch all samples weigh the same (a batch model must predict the whole
        segment). A per-sample factor ``lambda_s`` over ``N`` samples corresponds to
        ``lambda_s ** N``.
    passes : int, default 50
        Maximum number of parameter updates (passes over the batch) per batch; the passes stop
        earlier when the relative cost decrease falls below ``tol``.
    initial_covariance : float or array_like, default 1e4
        ``P_0`` (scalar times identity, a diagonal, or a full matrix), in units of the noise
        variance, as MATLAB's ``InitialParameterCovariance``. Large means a weak prior.
    offset : {"fixed", "input", "output"}, default "fixed"
        Which operating point to estimate: none (the offsets of ``initial_model`` or
        ``u_offset`` / ``y_offset``), the input offset ``u_offset`` (dead-zone current,
        kiss-point command), or the output offset ``y_offset``.
    u_offset, y_offset : float, optional
        Offsets when there is no ``initial_model`` (default 0): fixed values, or the
        starting value of the estimated one.
    stability_radius : float, default 0.999
        All poles of the returned models satisfy ``|p| <= stability_radius < 1``.
    enable_adaptation : bool, default True
        False freezes the model (like ``recursiveOE``'s ``EnableAdaptation``): ``update``
        only reports the fit. The attribute may be changed between batches.
    tol : float, default 1e-10
        Relative cost decrease below which the passes stop.
    min_samples : int, optional
        Shortest batch accepted (default ``2 * number of parameters``).
    """

    def __init__(
        self,
        nb: int,
        nf: int,
        nk: int,
        *,
        sample_time_s: float = 1.0,
        initial_model: OutputErrorModel | None = None,
        forgetting: float = 0.9,
        passes: int = 50,
        initial_covariance: float | ArrayLike = 1e4,
        offset: OffsetMode = "fixed",
        u_offset: float | None = None,
        y_offset: float | None = None,
        stability_radius: float = 0.999,
        enable_adaptation: bool = True,
        tol: float = 1e-10,
        min_samples: int | None = None,
    ) -> None:
        self.nb = integer_in(nb, "nb", 1, MAX_ORDER)
        self.nf = integer_in(nf, "nf", 0, MAX_ORDER)
        self.nk = integer_in(nk, "nk", 0, MAX_DELAY)
        passes = integer_in(passes, "passes", 1, 100_000)
        forgetting = finite_real(forgetting, "forgetting")
        if not (0.0 < forgetting <= 1.0):
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        stability_radius = finite_real(stability_radius, "stability_radius")
        if not (0.0 < stability_radius < 1.0):
            raise ValueError(f"stability_radius must be in (0, 1), got {stability_radius!r}")
        if offset not in ("fixed", "input", "output"):
            raise ValueError(f"offset must be 'fixed', 'input' or 'output', got {offset!r}")
        sample_time_s = finite_real(sample_time_s, "sample_time_s")
        if not sample_time_s > 0:
            raise ValueError(f"sample_time_s must be positive and finite, got {sample_time_s!r}")
        tol = finite_real(tol, "tol")
        if not (tol >= 0):
            raise ValueError(f"tol must be >= 0, got {tol!r}")
        if min_samples is not None:
            min_samples = integer_in(min_samples, "min_samples", 1, 10**9)
        self.sample_time_s = float(sample_time_s)
        self.forgetting = float(forgetting)
        self.passes = int(passes)
        self.offset: OffsetMode = offset
        self.stability_radius = float(stability_radius)
        self.enable_adaptation = bool(enable_adaptation)
        self.tol = float(tol)
        self.n_params = self.nb + self.nf + (0 if offset == "fixed" else 1)
        self.min_samples = 2 * self.n_params if min_samples is None else int(min_samples)
        if self.min_samples < self.n_params:
            raise ValueError(f"min_samples must be >= the number of parameters "
                             f"{self.n_params}, got {min_samples!r}")

        p0 = np.asarray(initial_covariance, dtype=float)
        if p0.ndim == 0:
            p0 = np.eye(self.n_params) * float(p0)
        elif p0.ndim == 1:
            p0 = np.diag(p0)
        if p0.shape != (self.n_params, self.n_params) or not np.all(np.isfinite(p0)):
            raise ValueError(f"initial_covariance must be a positive scalar, {self.n_params} "
                             f"diagonal values or a {self.n_params}x{self.n_params} matrix")
        try:
            self._info0 = linalg.cho_solve(linalg.cho_factor(p0), np.eye(self.n_params))
        except linalg.LinAlgError as exc:
            raise ValueError("initial_covariance must be symmetric positive definite") from exc
        self._info0 = 0.5 * (self._info0 + self._info0.T)

        self._model: OutputErrorModel | None = None
        self._info: np.ndarray | None = None
        self._noise_var = float("nan")
        self.history: list[UpdateReport] = []
        self.last_report: UpdateReport | None = None

        if initial_model is not None:
            if not isinstance(initial_model, OutputErrorModel):
                raise ValueError("initial_model must be an OutputErrorModel")
            if (initial_model.nb, initial_model.nf, initial_model.nk) != (nb, nf, nk):
                raise ValueError(
                    f"initial_model has structure nb={initial_model.nb}, nf={initial_model.nf}, "
                    f"nk={initial_model.nk}; the estimator has nb={nb}, nf={nf}, nk={nk}")
            for name, val, mval in (("u_offset", u_offset, initial_model.u_offset),
                                    ("y_offset", y_offset, initial_model.y_offset)):
                if val is not None and val != mval:
                    raise ValueError(f"{name}={val!r} conflicts with initial_model.{name}={mval!r}")
            model = initial_model.replace(sample_time_s=self.sample_time_s)
            stable = model.stabilized(self.stability_radius)
            if stable is not model:
                logger.warning("initial model has a pole at |p| = %.6g outside the stability "
                               "radius %.6g; poles projected inside",
                               float(np.max(np.abs(model.poles))), self.stability_radius)
            self._model = stable
            self._info = self._info0.copy()
            self._u0 = stable.u_offset
            self._y0 = stable.y_offset
            self._offset_given = True
        else:
            self._u0 = 0.0 if u_offset is None else float(u_offset)
            self._y0 = 0.0 if y_offset is None else float(y_offset)
            self._offset_given = {"input": u_offset is not None,
                                  "output": y_offset is not None}.get(offset, True)
            for name, val in (("u_offset", self._u0), ("y_offset", self._y0)):
                if not np.isfinite(val):
                    raise ValueError(f"{name} must be finite, got {val!r}")

    # ------------------------------------------------------------------ public state
    @property
    def model(self) -> OutputErrorModel | None:
        """The current model (None before the first batch without an initial model)."""
        return self._model

    @property
    def models(self) -> list[OutputErrorModel]:
        """The model after each update, oldest first."""
        return [r.model for r in self.history]

    @property
    def parameters(self) -> np.ndarray | None:
        """Current ``theta = [b, f(, offset)]``."""
        return None if self._model is None else self._theta_of(self._model)

    @property
    def covariance(self) -> np.ndarray | None:
        """``P = R^{-1}`` carried to the next batch (covariance / noise variance)."""
        if self._info is None:
            return None
        return np.linalg.inv(self._info)

    @property
    def noise_variance(self) -> float:
        """Residual variance ``SSE / (N - n_params)`` of the last accepted batch."""
        return self._noise_var

    @property
    def parameter_covariance(self) -> np.ndarray | None:
        """Estimated covariance of ``theta``: ``noise_variance * P``."""
        p = self.covariance
        return None if p is None else self._noise_var * p

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue estimating elsewhere, as a JSON-safe dict (schema 1).

        Returns
        -------
        dict
            Settings and learned state (not :attr:`history`); rebuild with
            :meth:`from_state_dict`. The keys are listed in
            :func:`identification.estimator_state.state_dict`.
        """
        return estimator_state.state_dict(self)

    @classmethod
    def from_state_dict(cls, d: Mapping[str, Any]) -> BatchRecursiveOE:
        """Estimator rebuilt from :meth:`state_dict` (e.g. read back with ``json.load``).

        Parameters
        ----------
        d : mapping
            A dict written by :meth:`state_dict` (schema 1).

        Returns
        -------
        BatchRecursiveOE
            Continues bit-identically to the estimator the dict was taken from; empty
            :attr:`history`, :attr:`last_report` restored.

        Raises
        ------
        ValueError
            A malformed state; the message names the key (see
            :func:`identification.estimator_state.estimator_from_state`).
        """
        return estimator_state.estimator_from_state(d, cls=cls)

    def snapshot(self) -> estimator_state.EstimatorSnapshot:
        """A cheap, exact in-memory copy of the learned state, for :meth:`restore`.

        Returns
        -------
        EstimatorSnapshot
            Model, information matrix, noise variance, offsets, :attr:`last_report` and the
            length of :attr:`history`; not the settings. See
            :func:`identification.estimator_state.snapshot`.
        """
        return estimator_state.snapshot(self)

    def restore(self, snapshot: estimator_state.EstimatorSnapshot) -> None:
        """Revert to the learned state of a :meth:`snapshot` (e.g. the last good models).

        The estimator then continues exactly as it would have from the moment of the
        snapshot; :attr:`history` is truncated to it; the settings are left as they are.

        Parameters
        ----------
        snapshot : EstimatorSnapshot
            From :meth:`snapshot` of an estimator of the same structure.

        Raises
        ------
        ValueError
            If the snapshot comes from an estimator of another structure (``nb, nf, nk``,
            offset mode, sample time).
        """
        estimator_state.restore(self, snapshot)

    # ------------------------------------------------------------------ parametrisation
    def _theta_of(self, model: OutputErrorModel) -> np.ndarray:
        parts = [model.b, model.f]
        if self.offset == "input":
            parts.append([model.u_offset])
        elif self.offset == "output":
            parts.append([model.y_offset])
        return np.concatenate(parts).astype(float)

    def _unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        b = theta[:self.nb]
        f = theta[self.nb:self.nb + self.nf]
        u0, y0 = self._u0, self._y0
        if self.offset == "input":
            u0 = float(theta[-1])
        elif self.offset == "output":
            y0 = float(theta[-1])
        return b, f, u0, y0

    def _model_of(self, theta: np.ndarray) -> OutputErrorModel:
        b, f, u0, y0 = self._unpack(theta)
        return OutputErrorModel(b.copy(), f.copy(), self.nk, sample_time_s=self.sample_time_s,
                                u_offset=u0, y_offset=y0)

    # ------------------------------------------------------------------ prediction
    def _check_finite(self, theta: np.ndarray) -> None:
        """Raise the model's ``ValueError`` if ``theta`` or the offsets are not finite."""
        b, f, u0, y0 = self._unpack(theta)
        if not (math.isfinite(u0) and math.isfinite(y0) and np.isfinite(theta).all()):
            # the model's own checks raise the error
            OutputErrorModel(b, f, self.nk, u_offset=u0, y_offset=y0)

    def _simulate(self, theta: np.ndarray, data: _Batch) -> np.ndarray:
        """Free-run prediction (absolute) of the batch at ``theta``.

        The arithmetic of :meth:`OutputErrorModel.simulate` from the batch's past values
        (:func:`~identification.oe_model.filter_coefficients`,
        :func:`~identification.oe_model.initial_state`, ``lfilter``), bit for bit, in one
        compiled call (:func:`identification._kernels.simulate`) without building a model:
        the LM passes call it on every candidate step.
        """
        self._check_finite(theta)
        u, _, yp, has_yp, up, has_up = data.kernel_args
        return _kernels.simulate(_kernel_array(theta), self.nb, self.nf,
                                 self.nk, _OFFSET_MODES[self.offset], self._u0, self._y0, u,
                                 yp, has_yp, up, has_up)

    def _predict(self, theta: np.ndarray, data: _Batch
                 ) -> tuple[np.ndarray, np.ndarray, bool]:
        """:meth:`_simulate` plus the residual ``y - yhat`` and whether ``yhat`` is finite."""
        self._check_finite(theta)
        u, y, yp, has_yp, up, has_up = data.kernel_args
        return _kernels.simulate_residual(_kernel_array(theta), self.nb, self.nf, self.nk,
                                          _OFFSET_MODES[self.offset], self._u0, self._y0,
                                          u, y, yp, has_yp, up, has_up)

    def _jacobian(self, theta: np.ndarray, yhat: np.ndarray, data: _Batch) -> np.ndarray:
        """``d yhat / d theta`` (filtered regressors), shape (N, n_params).

        Compiled (:func:`identification._kernels.jacobian_into`), bit for bit the
        arithmetic of building ``phi`` from the batch's deviations, filtering its rows by
        ``1 / F`` with ``lfilter`` and, for an estimated offset, differencing two
        simulations.
        """
        jac = np.empty((data.n, self.n_params))
        self._jacobian_into(jac, _kernel_array(theta), _kernel_array(yhat), data)
        return jac

    def _jacobian_into(self, out: np.ndarray, theta: np.ndarray, yhat: np.ndarray,
                       data: _Batch) -> None:
        """Write :meth:`_jacobian` into ``out[:N]`` (C-ordered, ``n_params`` columns)."""
        if self.offset != "fixed" and not (
                math.isfinite(self._u0) and math.isfinite(self._y0)
                and np.isfinite(theta).all()):
            # the offset column simulates theta + e_last: the model's checks raise
            theta_1 = theta.copy()
            theta_1[-1] += 1.0
            self._check_finite(theta_1)
        u, _, yp, has_yp, up, has_up = data.kernel_args
        _kernels.jacobian_into(out, theta, yhat, self.nb, self.nf, self.nk,
                               _OFFSET_MODES[self.offset], self._u0, self._y0, u, yp,
                               has_yp, up, has_up)

    # ------------------------------------------------------------------ initialisation
    def _start_models(self, data: _Batch) -> list[tuple[OutputErrorModel, bool]]:
        """Starting models for the first batch: ARX, then Steiglitz-McBride iterations.

        A least-squares ARX fit is biased by output noise, and Gauss-Newton from a biased
        start can stall in a local minimum of the OE cost. Refitting the ARX equations on
        data filtered by ``1 / F`` (Steiglitz-McBride) removes most of that bias. Every
        candidate is projected inside the stability radius. Returned (with whether a
        projection was needed): the candidate whose free-run simulation fits the batch best,
        the ARX fit and the last Steiglitz-McBride iterate, without duplicates.
        """
        n, nb, nf, nk = data.n, self.nb, self.nf, self.nk
        m_u = nb + nk - 1
        affine = self.offset != "fixed" and not self._offset_given
        past_known = not affine or (data.u_past is not None and data.y_past is not None)
        uo, yo = (0.0, 0.0) if affine else (self._u0, self._y0)
        if past_known:
            # common time base from k = -lead; past values "at rest" are known deviations
            lead = max(m_u, nf)
            up = (np.zeros(m_u) if data.u_past is None else data.u_past - uo)
            yp = (np.zeros(nf) if data.y_past is None else data.y_past - yo)
            up = np.pad(up, (lead - m_u, 0), mode="edge") if up.size else np.zeros(lead)
            yp = np.pad(yp, (lead - nf, 0), mode="edge") if yp.size else np.zeros(lead)
            first = lead
        else:
            # the rest values are the unknown offsets: use only rows with measured regressors
            lead = 0
            up, yp = np.zeros(0), np.zeros(0)
            first = max(m_u, nf)
        du = np.concatenate([up, data.u - uo])
        dy = np.concatenate([yp, data.y - yo])
        ones = np.ones(du.size)
        rows = np.arange(first, lead + n)
        if rows.size < self.n_params:
            rows = np.arange(max(m_u, nf), lead + n)

        best: tuple[OutputErrorModel, bool] | None = None
        best_sse = np.inf
        tried: list[tuple[OutputErrorModel, bool]] = []
        f_filter = np.zeros(0)
        for _ in range(_START_ITERATIONS):
            if f_filter.size:
                den = np.concatenate([[1.0], f_filter])
                duf, dyf, onef = (signal.lfilter([1.0], den, x) for x in (du, dy, ones))
            else:
                duf, dyf, onef = du, dy, ones
            cols = [duf[rows - nk - j] for j in range(nb)]
            cols += [-dyf[rows - i] for i in range(1, nf + 1)]
            if affine:
                cols.append(onef[rows])
            sol = np.linalg.lstsq(np.column_stack(cols), dyf[rows], rcond=None)[0]
            b, f = sol[:nb], sol[nb:nb + nf]
            u0, y0 = self._u0, self._y0
            if affine:
                c = float(sol[-1])
                b1, f1 = float(np.sum(b)), 1.0 + float(np.sum(f))
                if self.offset == "input" and abs(b1) > 1e-12:
                    u0 = (f1 * y0 - c) / b1
                elif self.offset == "output" and abs(f1) > 1e-12:
                    y0 = (c + b1 * u0) / f1
            if not (np.all(np.isfinite(sol)) and np.isfinite(u0) and np.isfinite(y0)):
                break
            model = OutputErrorModel(b, f, nk, sample_time_s=self.sample_time_s,
                                     u_offset=u0, y_offset=y0)
            stable = model.stabilized(self.stability_radius)
            yhat = self._simulate(self._theta_of(stable), data)
            sse = float(np.sum((data.y - yhat) ** 2)) if np.all(np.isfinite(yhat)) else np.inf
            tried.append((stable, stable is not model))
            if best is None or sse < best_sse:
                best, best_sse = tried[-1], sse
            if f_filter.size and np.allclose(stable.f, f_filter, rtol=1e-9, atol=1e-12):
                break
            f_filter = np.asarray(stable.f)
        if best is None:
            raise ValueError("cannot initialise the model: the least-squares start is not finite")
        starts = [best]
        for cand in (tried[0], tried[-1]):
            if not any(np.allclose(cand[0].f, s[0].f) and np.allclose(cand[0].b, s[0].b)
                       for s in starts):
                starts.append(cand)
        if any(p for _, p in starts):
            logger.info("identification: starting model(s) projected inside radius %.6g",
                        self.stability_radius)
        return starts

    # ------------------------------------------------------------------ update
    def update(
        self,
        u: ArrayLike,
        y: ArrayLike,
        *,
        y_past: ArrayLike | None = None,
        u_past: ArrayLike | None = None,
    ) -> OutputErrorModel:
        """Use one batch of data; return the new model (the previous one if refused).

        Parameters
        ----------
        u, y : array_like, shape (N,)
            Input and measured output of the batch, absolute values.
        y_past, u_past : float or array_like, optional
            Past values before the batch, with the conventions of
            :meth:`OutputErrorModel.simulate` (scalar held, or ``nf`` / ``nb + nk - 1``
            values oldest first). Default: at rest at the model's offsets.

        Returns
        -------
        OutputErrorModel
            The model after the update; :attr:`last_report` says what happened.

        Raises
        ------
        ValueError
            NaN/inf, lengths that differ, a batch shorter than ``min_samples``, past values of
            the wrong shape; a non-informative batch when there is no model to fall back on.
        """
        u_arr = _as_1d_finite(u, "u")
        y_arr = _as_1d_finite(y, "y")
        if u_arr.size != y_arr.size:
            raise ValueError(f"u and y must have the same length, got {u_arr.size} and "
                             f"{y_arr.size}")
        if u_arr.size < self.min_samples:
            raise ValueError(f"batch of {u_arr.size} samples is too short for {self.n_params} "
                             f"parameters (min_samples={self.min_samples})")
        m_u = self.nb + self.nk - 1
        # validate shapes now (raises ValueError naming the argument)
        up_chk = None if u_past is None else _past(u_past, m_u, 0.0, "u_past")
        yp_chk = None if y_past is None else _past(y_past, self.nf, 0.0, "y_past")
        data = _Batch(u_arr, y_arr, y_past=yp_chk, u_past=up_chk)

        refusal = self._information_refusal(data)
        if refusal is not None:
            if self._model is None:
                raise ValueError(f"cannot initialise the model: {refusal}")
            logger.warning("identification update refused: %s; previous model kept", refusal)
            return self._finish_refused(data, refusal)

        if not self.enable_adaptation:
            if self._model is None:
                raise ValueError("adaptation is disabled and there is no model yet "
                                 "(give initial_model)")
            logger.info("identification: adaptation disabled, model frozen")
            return self._finish_refused(data, "adaptation disabled (model frozen)")

        if self._model is None:
            # first batch: the best of a few least-squares starts, each with the weak prior
            # P0 centred on itself (as recursiveOE's initial parameters)
            info_prior = self._info0.copy()
            sqrt_info = linalg.cholesky(info_prior, lower=False)
            result, projected = None, False
            for start, start_projected in self._start_models(data):
                trial = self._passes(self._theta_of(start), sqrt_info, data)
                if result is None or trial["cost_after"] < result["cost_after"]:
                    result, projected = trial, start_projected
            assert result is not None
            fit_before = float("nan")
            prev_model = None
        else:
            prev_model = self._model
            theta_prior = self._theta_of(prev_model)
            info_prior = (self.forgetting * self._info
                          + (1.0 - self.forgetting) * self._info0)
            fit_before = nrmse_fit(y_arr, self._simulate(theta_prior, data))
            projected = False
            sqrt_info = linalg.cholesky(0.5 * (info_prior + info_prior.T), lower=False)
            result = self._passes(theta_prior, sqrt_info, data)
        theta_new = result["theta"]
        projected = projected or result["shortened"]
        yhat_new = result["yhat"]
        cand_fit = (nrmse_fit(y_arr, yhat_new) if np.all(np.isfinite(yhat_new))
                    else float("nan"))

        problem = None
        if not (np.all(np.isfinite(theta_new)) and np.isfinite(cand_fit)):
            problem = "the estimate is not finite"
        elif not poles_within(theta_new[self.nb:self.nb + self.nf],
                              self.stability_radius * (1.0 - POLE_MARGIN)):
            problem = "the estimate has a pole outside the stability radius"
        elif prev_model is not None and cand_fit < fit_before - 1e-9:
            problem = (f"the estimate fits the batch worse than the previous model "
                       f"({cand_fit:.4f} % < {fit_before:.4f} %)")
        if problem is not None:
            if prev_model is None:
                raise ValueError(f"cannot initialise the model: {problem}")
            logger.warning("identification update refused: %s; previous model kept", problem)
            return self._finish_refused(data, problem, candidate_fit=cand_fit,
                                        cost_before=result["cost_before"],
                                        cost_after=result["cost_after"],
                                        passes=result["passes"], evals=result["evals"])

        new_model = self._model_of(theta_new)
        # information carried to the next batch: prior + data at the final estimate
        jac = self._jacobian(theta_new, yhat_new, data)
        r_fac = np.linalg.qr(np.vstack([sqrt_info, jac]), mode="r")
        info_new = r_fac.T @ r_fac
        self._info = 0.5 * (info_new + info_new.T)
        self._model = new_model
        dof = max(data.n - self.n_params, 1)
        self._noise_var = float(np.sum((y_arr - yhat_new) ** 2) / dof)
        reason = f"updated: {result['passes']} pass(es), {result['stop']}"
        if result["shortened"]:
            reason += (f"; {result['shortened']} trial step(s) had a pole outside "
                       f"{self.stability_radius} and were projected back inside")
            logger.info("identification: %d trial step(s) would have made F unstable "
                        "(a pole beyond %.6g); projected back inside", result["shortened"],
                        self.stability_radius)
        report = UpdateReport(
            model=new_model, accepted=True, reason=reason, fit_before_pct=fit_before,
            fit_after_pct=cand_fit, candidate_fit_pct=cand_fit, n_samples=data.n,
            passes=result["passes"], evaluations=result["evals"],
            cost_before=result["cost_before"], cost_after=result["cost_after"],
            projected=bool(projected), adaptation_enabled=True,
        )
        self._record(report)
        return new_model

    def _information_refusal(self, data: _Batch) -> str | None:
        """Why the batch carries no information, or None."""
        u_all = data.u if data.u_past is None else np.concatenate([data.u_past, data.u])
        scale_u = max(1.0, float(np.max(np.abs(u_all))))
        if np.ptp(u_all) <= 1e-12 * scale_u:
            return "the input is constant: it excites nothing"
        scale_y = max(1.0, float(np.max(np.abs(data.y))))
        if np.ptp(data.y) <= 1e-12 * scale_y:
            return "the output is constant: nothing to fit (input below a dead zone?)"
        return None

    def _finish_refused(
        self,
        data: _Batch,
        reason: str,
        *,
        candidate_fit: float = float("nan"),
        cost_before: float = float("nan"),
        cost_after: float = float("nan"),
        passes: int = 0,
        evals: int = 0,
    ) -> OutputErrorModel:
        assert self._model is not None
        yhat = self._simulate(self._theta_of(self._model), data)
        fit = nrmse_fit(data.y, yhat)
        report = UpdateReport(
            model=self._model, accepted=False, reason=reason, fit_before_pct=fit,
            fit_after_pct=fit, candidate_fit_pct=candidate_fit, n_samples=data.n,
            passes=passes, evaluations=evals, cost_before=cost_before, cost_after=cost_after,
            projected=False, adaptation_enabled=self.enable_adaptation,
        )
        self._record(report)
        return self._model

    def _record(self, report: UpdateReport) -> None:
        self.last_report = report
        self.history.append(report)

    def _passes(self, theta_prior: np.ndarray, sqrt_info: np.ndarray, data: _Batch) -> dict:
        """Levenberg-Marquardt passes on ``V_j`` from ``theta_prior``.

        Each pass linearises the free-run prediction at the current iterate (filtered
        regressors), and solves the damped square-root least-squares problem
        ``[J; S; sqrt(mu) I] d = [r; -S (theta - theta_prior); 0]`` in column-scaled
        coordinates (one SVD per pass, so retrying with more damping is cheap). A step is taken
        only if ``F`` stays within the stability radius and ``V_j`` decreases; ``mu`` follows
        Nielsen's update (shrinks toward Gauss-Newton on good steps, grows on bad ones).
        """
        radius = self.stability_radius
        radius_m = radius * (1.0 - POLE_MARGIN)
        nb, nf, nk = self.nb, self.nf, self.nk
        nbf = nb + nf
        n, p = data.n, self.n_params
        small_p = p <= _KERNEL_MAX_PARAMS
        mode, u0, y0 = _OFFSET_MODES[self.offset], self._u0, self._y0
        args = data.kernel_args

        theta = _kernel_array(theta_prior).copy()
        yhat, res, _ = self._predict(theta, data)
        # cost V_j = |y - yhat|^2 + |S (theta - theta_prior)|^2; res and pri are reused as
        # the right-hand side of the next pass (the same numbers the pass would compute)
        pri = sqrt_info @ (theta - theta_prior)
        v = float(res @ res + pri @ pri)
        v0 = v
        evals, passes, shortened = 1, 0, 0
        mu, nu = _MU_GAUSS_NEWTON, 2.0
        stop = "maximum number of passes reached"
        # [J; S], the prior's rows written once
        a_mat = np.empty((n + p, p))
        a_mat[n:] = sqrt_info
        u, y, yp, has_yp, up, has_up = args
        for _ in range(self.passes):
            # theta and the offsets are finite here (checked by the first prediction, and
            # by the candidates' status), so the Jacobian needs no checks
            _kernels.jacobian_into(a_mat, theta, yhat, nb, nf, nk, mode, u0, y0, u, yp,
                                   has_yp, up, has_up)
            rhs = np.concatenate([res, -pri])
            if p >= 2:
                a_scaled, scale = _kernels.scaled_columns(a_mat)
            else:  # numpy sums a single column pairwise
                scale = np.linalg.norm(a_mat, axis=0)
                scale[scale == 0.0] = 1.0
                a_scaled = a_mat / scale
            u_svd, sv, vt = np.linalg.svd(a_scaled, full_matrices=False)
            c = u_svd.T @ rhs
            v_t = vt.T
            accepted = False
            for _attempt in range(_MAX_DAMPING_TRIES):
                mu_used = mu
                if small_p:
                    w, predicted = _kernels.lm_weights(sv, c, mu)
                else:
                    w = sv / (sv**2 + mu) * c
                    predicted = float(np.sum(c**2 * (1.0 - (mu / (sv**2 + mu)) ** 2)))
                cand, step, status, y_c, res_c, finite = _kernels.lm_candidate(
                    theta, v_t @ w, scale, radius_m, nb, nf, nk, mode, u0, y0, *args)
                ok = status != 0  # 0: not finite
                if status == 1:
                    # project the step back: poles reflected / pulled inside the radius
                    shortened += 1
                    f_in = stabilized_f(cand[nb:nbf], radius)
                    cand[nb:nbf] = f_in
                    if math.isfinite(f_in.sum()):  # then cand is finite: no checks needed
                        y_c, res_c, finite = _kernels.simulate_residual(
                            cand, nb, nf, nk, mode, u0, y0, *args)
                    else:
                        y_c, res_c, finite = self._predict(cand, data)
                if ok:
                    evals += 1
                    if finite:
                        pri_c = sqrt_info @ (cand - theta_prior)
                        v_c = float(res_c @ res_c + pri_c @ pri_c)
                    else:
                        v_c = np.inf
                    ok = v_c < v
                if ok:
                    rho = (v - v_c) / max(predicted, _TINY)
                    mu *= max(0.1, 1.0 - (2.0 * min(rho, 1.0) - 1.0) ** 3)
                    nu = 2.0
                    accepted = True
                    break
                mu *= nu
                nu *= 2.0
            if not accepted:
                stop = "converged (no step decreases the cost)"
                break
            passes += 1
            rel = (v - v_c) / max(v, _TINY)
            theta, yhat, v, res, pri = cand, y_c, v_c, res_c, pri_c
            # a short or unproductive step only means convergence if it was (nearly) a full
            # Gauss-Newton step; heavily damped steps are short anyway
            if mu_used <= _MU_GAUSS_NEWTON and (
                    rel <= self.tol
                    or math.sqrt(step.dot(step)) <= self.tol * (math.sqrt(theta.dot(theta))
                                                                + self.tol)):
                stop = "converged (relative cost decrease below tol)"
                break
        return {"theta": theta, "yhat": yhat, "cost_before": v0, "cost_after": v,
                "passes": passes, "evals": evals, "shortened": shortened, "stop": stop}


@dataclass(frozen=True)
class _Batch:
    """Validated batch: absolute signals and past values (arrays or None)."""

    u: np.ndarray
    y: np.ndarray
    y_past: np.ndarray | None
    u_past: np.ndarray | None

    @property
    def n(self) -> int:
        return self.u.size

    @cached_property
    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, np.ndarray, bool]:
        """``(u, y, y_past, has_y_past, u_past, has_u_past)`` for :mod:`._kernels`: float64
        C-contiguous arrays (the same values), an empty array and False for past values
        at rest."""
        def arr(x: np.ndarray | None) -> np.ndarray:
            return _EMPTY if x is None else _kernel_array(x)
        return (arr(self.u), arr(self.y), arr(self.y_past), self.y_past is not None,
                arr(self.u_past), self.u_past is not None)


_EMPTY = np.zeros(0)


def _kernel_array(x: ArrayLike) -> np.ndarray:
    """``x`` as the kernels' one array type: float64, C-contiguous, aligned and writeable
    (numba compiles another version for each other kind; a copy only when needed)."""
    return np.require(x, dtype=float, requirements=["C", "A", "W"])
