"""The bench's fixed-step integrator, compiled with numba.

Why a compiled kernel: the hydraulics are stiff (oil column against the piston and the
cushion spring, the valve's pressure-feedback loop at a few hundred rad/s, laminar
orifices near zero pressure drop), so the integrator takes 10 implicit sub-steps per
1 kHz sensor sample, 20 000 per simulated 2 s engagement, each with branching (spool
stick-slip, piston stops and contact, clutch lock-up). Vectorised numpy cannot express
that sequential logic; numba runs it at well over 200x real time on one core.

Scheme (per sub-step of length h)
---------------------------------
* Coil current: exact first-order response to the commanded current.
* Spool, valve pressure, chamber pressure, piston: linearly implicit (backward) Euler on
  the coupled system; the flows are linearised at the start of the step. The coupling is
  a chain (spool velocity - valve pressure - chamber pressure - piston velocity), so the
  4x4 system is tridiagonal and is solved by the Thomas algorithm in closed form. This is
  unconditionally stable for the stiff modes.
* Spool friction: Karnopp-style stick-slip, solved implicitly: the spool stays stuck while
  the force needed to hold it is below the static friction; a velocity reversal within a
  step sticks it.
* Piston: massless (its natural frequency against the oil column is above 10 kHz, far
  beyond the 1 kHz sensors), on a rest stop, free, or engaged on the plates' cushion
  spring. The free -> engaged event (contact) is located exactly: the step is split at the
  contact instant by a secant iteration on the step length.
* Output shaft (rigid shaft, input held: the default bench): semi-implicit Euler with the
  torque of the step; the lock-up event (slip speed crossing zero) is located exactly
  within the step (the torque is constant over the step, so the crossing instant is
  linear) and the clutch then sticks (Modelica-style stuck mode: the clutch carries the
  load torque while the static capacity allows, with no chattering).
* Driveline with a compliant shaft or a governed input (:func:`_driveline`): the drum
  (inertia and PI speed governor), the hub and the load, with the clutch torque of the
  step between drum and hub, integrated by the trapezoidal rule (implicit and free of
  numerical damping: a 20 Hz mode keeps its frequency and damping ratio to ~1e-5). Bodies
  joined by the stuck clutch or a rigid shaft are lumped; the joint equations are solved
  in closed form. Lock-up is located as above; the clutch then sticks while the torque it
  must carry stays within the static capacity.

All quantities are SI. Parameters come as a flat float array indexed by the ``P_*``
constants, state as a float array indexed by the ``S_*`` constants.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np
from numba import njit, types
from numba.extending import is_jitted

# ---- parameter indices --------------------------------------------------------------
(P_H, P_TAU_COIL, P_F1, P_F2, P_MS, P_KS, P_FS0, P_AFB, P_CV, P_FC, P_FSTAT, P_XAT,
 P_XPA, P_XMAX, P_WPA, P_WAT, P_ALEAK, P_KQ, P_DPTR, P_PS, P_CL, P_RLAM, P_RTURB,
 P_VC0, P_BETA, P_GLEAK, P_GBLEED, P_AP, P_FR0, P_KR, P_GAP, P_KCUSH, P_CP, P_NRM,
 P_MUSCALE, P_MUPEAK, P_KDRAG, P_NSURF, P_H0, P_J, P_WIN, P_TLOAD, P_CLOAD,
 P_SENS_DECAY, P_KFF, P_JL, P_JH, P_K, P_D, P_JIN, P_KP, P_KI, P_TGMAX, P_COMPLIANT, P_HELD,
 P_GENERAL, P_HYDRAULICS_ONLY) = range(57)
N_PARAMS = 57
# P_HYDRAULICS_ONLY: 0 for every engagement; 1 only in the parameter copy of
# :func:`hydraulics_parameters` (valve, line and clutch piston; no driveline)

# ---- state indices ------------------------------------------------------------------
# S_WOUT, S_ALPHA: the load; S_THOUT: the hub angle (read by the output speed sensor)
(S_I, S_X, S_V, S_PV, S_PC, S_Z, S_WOUT, S_THOUT, S_THIN, S_PSENS, S_PMODE, S_STUCK,
 S_SPSTUCK, S_T, S_TCONTACT, S_TLOCK, S_TORQUE, S_FN, S_ALPHA, S_WIN, S_WHUB, S_PHI, S_XI,
 S_TSHAFT, S_TIN) = range(25)
N_STATE = 25

# piston modes
REST, FREE, ENGAGED = 0.0, 1.0, 2.0

# ---- recorded signals per sensor sample ---------------------------------------------
# (O_WIN, O_WHUB, O_TSHAFT, O_TIN are kept up by the driveline path only, see P_GENERAL)
(O_I, O_PV, O_PC, O_Z, O_TORQUE, O_WOUT, O_ALPHA, O_FN, O_THOUT, O_THIN, O_PSENS,
 O_X, O_WIN, O_WHUB, O_TSHAFT, O_TIN) = range(16)
N_OUT = 16


def initial_state(params: np.ndarray) -> np.ndarray:
    """The disengaged bench at rest: no current, no pressure, hub and load standing.

    The input turns at its set point; a governed input starts in equilibrium with the drag
    torque of the open clutch (its integrator holds that torque).
    """
    s = np.zeros(N_STATE)
    s[S_PMODE] = REST
    s[S_SPSTUCK] = 1.0
    s[S_TCONTACT] = np.nan
    s[S_TLOCK] = np.nan
    s[S_WIN] = params[P_WIN]
    drag = params[P_KDRAG] * params[P_WIN] / (params[P_GAP] / params[P_NSURF] + params[P_H0])
    s[S_TIN] = drag
    if params[P_HELD] < 0.5:
        s[S_XI] = min(drag, params[P_TGMAX])
    return s


@njit(cache=True, inline="always")
def _phi(dp: float, dptr: float) -> tuple[float, float]:
    """Orifice pressure function with a smooth laminar-turbulent transition.

    ``phi = dp / (dp^2 + dptr^2)^(1/4)``: ``sqrt(|dp|)`` for ``|dp| >> dptr`` (turbulent),
    linear for ``|dp| << dptr`` (laminar). Returns (phi, dphi/ddp).
    """
    r = dp * dp + dptr * dptr
    q = r ** -0.25
    return dp * q, (0.5 * dp * dp + dptr * dptr) * q / r


@njit(cache=True, inline="always")
def _line_flow(dp: float, rlam: float, rturb: float) -> tuple[float, float]:
    """Flow through the feed line (laminar passage in series with a turbulent orifice).

    Solves ``dp = rlam Q + rturb Q |Q|``; returns (Q, dQ/ddp).
    """
    a = abs(dp)
    q = 2.0 * a / (rlam + math.sqrt(rlam * rlam + 4.0 * rturb * a))
    g = 1.0 / (rlam + 2.0 * rturb * q)
    return (q if dp >= 0.0 else -q), g


@njit(cache=True, inline="always")
def _tri4(a11, a12, ra, a21, a22, a23, rc, a32, a33, a34, rd, a43, a44, re):
    """Solve the tridiagonal system [a11 a12; a21 a22 a23; a32 a33 a34; a43 a44] x = r."""
    c1 = a12 / a11
    d1 = ra / a11
    m2 = a22 - a21 * c1
    c2 = a23 / m2
    d2 = (rc - a21 * d1) / m2
    m3 = a33 - a32 * c2
    c3 = a34 / m3
    d3 = (rd - a32 * d2) / m3
    m4 = a44 - a43 * c3
    x4 = (re - a43 * d3) / m4
    x3 = d3 - c3 * x4
    x2 = d2 - c2 * x3
    x1 = d1 - c1 * x2
    return x1, x2, x3, x4


@njit(cache=True, inline="always")
def _body(a: float, w0: float, u: float, c: float, xi0: float, kg: float, w_ref: float,
          sat: float, t_max: float) -> tuple[float, float]:
    """Mean speed of a body over a trapezoidal step as ``w_mean = f - m T_out``: (f, m).

    ``a = 2 J / h``; ``u`` external torque (constant over the step); ``c`` viscous damping
    to ground; ``T_out`` the torque the body delivers through a shaft. Speed governor:
    ``sat = 0`` linear PI ``xi0 + kg (w_ref - w_mean)``, ``sat = +-1`` its torque limit
    ``sat t_max``; ``kg = xi0 = 0`` for none.
    """
    if sat == 0.0:
        den = a + kg + c
        return (a * w0 + u + xi0 + kg * w_ref) / den, 1.0 / den
    den = a + c
    return (a * w0 + u + sat * t_max) / den, 1.0 / den


@njit(cache=True, inline="always")
def _shaft(k: float, g: float, phi0: float, f1: float, m1: float, f2: float,
           m2: float) -> float:
    """Mean shaft torque over a trapezoidal step between body 1 (``f1 - m1 T``) and body 2
    (``f2 + m2 T``): ``T = k phi0 + g (w1 - w2)`` with ``g = k h / 2 + d``."""
    return (k * phi0 + g * (f1 - f2)) / (1.0 + g * (m1 + m2))


@njit(cache=True, inline="always")
def _capacity(p: np.ndarray, muy: np.ndarray, fn: float) -> float:
    """Static torque capacity of the clutch at normal force ``fn`` (N), N m."""
    return p[P_MUPEAK] * muy[0] * p[P_MUSCALE] * p[P_NRM] * fn


@njit(cache=True, inline="always")
def _slip_torque(p: np.ndarray, mux: np.ndarray, muy: np.ndarray, dw: float, fn: float,
                 z: float, sgn0: float) -> float:
    """Clutch torque while slipping at ``dw`` (rad/s), N m: friction with the plates
    pressed (``fn`` > 0; direction ``sgn0`` at ``dw`` = 0), else the oil film's drag at
    piston position ``z``."""
    if fn > 0.0:
        mu = p[P_MUSCALE] * np.interp(abs(dw), mux, muy)
        sgn = math.copysign(1.0, dw) if dw != 0.0 else sgn0
        return sgn * mu * p[P_NRM] * fn
    film = (p[P_GAP] - z) / p[P_NSURF] + p[P_H0]
    return p[P_KDRAG] * dw / film


@njit(cache=True)
def _driveline(s: np.ndarray, p: np.ndarray, mux: np.ndarray, muy: np.ndarray, fn: float,
               z_new: float, h: float) -> None:
    """Advance drum, hub and load by ``h`` (compliant shaft and/or governed input).

    Drum: ``J_in w_in' = T_gov - T_c`` (or held at ``P_WIN``); hub: ``J_h w_h' = T_c - T_s``;
    load: ``J_L w_L' = T_s - T_load - c_L w_L``; shaft ``T_s = k phi + d (w_h - w_L)``
    (or rigid: hub and load one body). Stuck clutch: drum and hub one body.
    """
    held = p[P_HELD] > 0.5
    compliant = p[P_COMPLIANT] > 0.5
    w_ref = p[P_WIN]
    win0 = s[S_WIN]
    wh0 = s[S_WHUB]
    wl0 = s[S_WOUT]
    phi0 = s[S_PHI]
    xi0 = s[S_XI]
    k = p[P_K]
    d = p[P_D]
    g = 0.5 * h * k + d
    jl = p[P_JL]
    jh = p[P_JH]
    jin = p[P_JIN]
    tl = p[P_TLOAD]
    cl = p[P_CLOAD]
    kp = p[P_KP]
    ki = p[P_KI]
    kg = kp + 0.5 * h * ki
    t_max = p[P_TGMAX]
    cap = _capacity(p, muy, fn)
    f_l, m_l = _body(2.0 * jl / h, wl0, -tl, cl, 0.0, 0.0, 0.0, 0.0, 0.0)
    sgn_hold = 1.0
    locked = False
    tg = 0.0
    sat = 0.0
    if s[S_STUCK] > 0.5:
        # drum and hub move as one body; the clutch carries what that takes
        ts = 0.0
        w1m = w_ref
        wlm = w_ref
        for _ in range(2):
            if compliant:
                if held:
                    f1 = w_ref
                    m1 = 0.0
                else:
                    f1, m1 = _body(2.0 * (jin + jh) / h, win0, 0.0, 0.0, xi0, kg, w_ref, sat,
                                   t_max)
                ts = _shaft(k, g, phi0, f1, m1, f_l, m_l)
                w1m = f1 - m1 * ts
                wlm = f_l + m_l * ts
            else:
                w1m, m1 = _body(2.0 * (jin + jh + jl) / h, win0, -tl, cl, xi0, kg, w_ref, sat,
                                t_max)
                wlm = w1m
            if held:
                break
            tg = xi0 + kg * (w_ref - w1m) if sat == 0.0 else sat * t_max
            if sat == 0.0 and abs(tg) > t_max:
                sat = math.copysign(1.0, tg)
                continue
            break
        w1 = w_ref if held else 2.0 * w1m - win0
        tc = ts if held else tg - jin * (w1 - win0) / h
        if abs(tc) <= cap:
            s[S_THIN] += 0.5 * h * (win0 + w1)
            s[S_THOUT] += 0.5 * h * (win0 + w1)
            s[S_WIN] = w1
            s[S_WHUB] = w1
            s[S_WOUT] = 2.0 * wlm - wl0 if compliant else w1
            if compliant:
                s[S_PHI] = phi0 + h * (w1m - wlm)
            if not held and sat == 0.0:
                s[S_XI] = xi0 + h * ki * (w_ref - w1m)
            s[S_TORQUE] = tc
            s[S_TIN] = tc if held else tg
            _driveline_outputs(s, p, tc, True)
            s[S_T] += h
            return
        s[S_STUCK] = 0.0
        sgn_hold = math.copysign(1.0, tc)
        sat = 0.0

    # --- slipping: the clutch torque of the step acts between drum and hub ---
    dw = win0 - wh0
    tc = _slip_torque(p, mux, muy, dw, fn, z_new, sgn_hold)
    if held:
        win1 = w_ref
        tg = tc
    else:
        a_in = 2.0 * jin / h
        wim, m1 = _body(a_in, win0, -tc, 0.0, xi0, kg, w_ref, 0.0, t_max)
        tg = xi0 + kg * (w_ref - wim)
        if abs(tg) > t_max:
            sat = math.copysign(1.0, tg)
            wim, m1 = _body(a_in, win0, -tc, 0.0, xi0, kg, w_ref, sat, t_max)
            tg = sat * t_max
        else:
            s[S_XI] = xi0 + h * ki * (w_ref - wim)
        win1 = 2.0 * wim - win0
    if compliant:
        fh, mh = _body(2.0 * jh / h, wh0, tc, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        ts = _shaft(k, g, phi0, fh, mh, f_l, m_l)
        whm = fh - mh * ts
        wlm = f_l + m_l * ts
        wh1 = 2.0 * whm - wh0
        wl1 = 2.0 * wlm - wl0
        s[S_PHI] = phi0 + h * (whm - wlm)
    else:
        whm, mh = _body(2.0 * (jh + jl) / h, wh0, tc - tl, cl, 0.0, 0.0, 0.0, 0.0, 0.0)
        wh1 = 2.0 * whm - wh0
        wl1 = wh1
    s[S_THIN] += 0.5 * h * (win0 + win1)
    s[S_THOUT] += 0.5 * h * (wh0 + wh1)
    dw1 = win1 - wh1
    if fn > 0.0 and dw != 0.0 and dw * dw1 <= 0.0:
        # lock-up within the step: drum and hub join (momentum kept), the clutch sticks
        theta = dw / (dw - dw1)
        if held:
            w = w_ref
        else:
            jb = jh if compliant else jh + jl
            w = (jin * win1 + jb * wh1) / (jin + jb)
        win1 = w
        wh1 = w
        if not compliant:
            wl1 = w
        s[S_STUCK] = 1.0
        locked = True
        if math.isnan(s[S_TLOCK]):
            s[S_TLOCK] = s[S_T] + theta * h
    s[S_WIN] = win1
    s[S_WHUB] = wh1
    s[S_WOUT] = wl1
    s[S_TORQUE] = tc
    s[S_TIN] = tg
    _driveline_outputs(s, p, tc, locked)
    s[S_T] += h


@njit(cache=True, inline="always")
def _driveline_outputs(s: np.ndarray, p: np.ndarray, tc: float, stuck: bool) -> None:
    """Shaft torque and load acceleration at the end of a driveline step."""
    wl = s[S_WOUT]
    load = p[P_TLOAD] + p[P_CLOAD] * wl
    if p[P_COMPLIANT] > 0.5:
        ts = p[P_K] * s[S_PHI] + p[P_D] * (s[S_WHUB] - wl)
        s[S_TSHAFT] = ts
        s[S_ALPHA] = (ts - load) / p[P_JL]
        return
    if stuck:
        # rigid shaft, clutch stuck, governed drum: one body of J_in + J_h + J_L
        t_in = s[S_XI] + p[P_KP] * (p[P_WIN] - wl)
        t_in = max(-p[P_TGMAX], min(p[P_TGMAX], t_in))
        alpha = (t_in - load) / (p[P_JIN] + p[P_JH] + p[P_JL])
    else:
        alpha = (tc - load) / (p[P_JH] + p[P_JL])
    s[S_ALPHA] = alpha
    s[S_TSHAFT] = load + p[P_JL] * alpha


@njit(cache=True)
def _step(s: np.ndarray, p: np.ndarray, mux: np.ndarray, muy: np.ndarray,
          i_cmd: float, h: float) -> None:
    """Advance the state ``s`` in place by ``h`` seconds with the current piston mode."""
    # coil current: exact first order towards the command
    cur = s[S_I] + (i_cmd - s[S_I]) * (1.0 - math.exp(-h / p[P_TAU_COIL]))
    s[S_I] = cur
    f_sol = p[P_F1] * cur + p[P_F2] * cur * cur

    x = s[S_X]
    v = s[S_V]
    pv = s[S_PV]
    pc = s[S_PC]
    z = s[S_Z]
    mode = s[S_PMODE]

    # --- valve flows, linearised at the start of the step ---
    kq = p[P_KQ]
    open_pa = x - p[P_XPA]
    open_at = p[P_XAT] - x
    a_pa = p[P_WPA] * open_pa if open_pa > 0.0 else 0.0
    a_at = (p[P_WAT] * open_at if open_at > 0.0 else 0.0) + p[P_ALEAK]
    phi_s, dphi_s = _phi(p[P_PS] - pv, p[P_DPTR])
    phi_t, dphi_t = _phi(pv, p[P_DPTR])
    q0 = kq * (a_pa * phi_s - a_at * phi_t) - p[P_GBLEED] * pv
    qx = kq * ((p[P_WPA] * phi_s if open_pa > 0.0 else 0.0)
               + (p[P_WAT] * phi_t if open_at > 0.0 else 0.0))
    qp = -kq * (a_pa * dphi_s + a_at * dphi_t) - p[P_GBLEED]
    ql0, gl = _line_flow(pv - pc, p[P_RLAM], p[P_RTURB])
    gk = p[P_GLEAK]
    qk0 = gk * pc
    cl = p[P_CL]
    cc = (p[P_VC0] + p[P_AP] * z) / p[P_BETA]

    # --- piston row ---
    engaged = mode == ENGAGED
    if mode == REST:
        a34 = 0.0
        a43 = 0.0
        a44 = 1.0
        re = 0.0
    else:
        kz = p[P_KR] + (p[P_KCUSH] if engaged else 0.0)
        f_pist = p[P_FR0] + p[P_KR] * z + (p[P_KCUSH] * (z - p[P_GAP]) if engaged else 0.0)
        a34 = p[P_AP]
        a43 = -p[P_AP]
        a44 = p[P_CP] + kz * h
        re = p[P_AP] * pc - f_pist

    a21 = -qx * h
    a22 = cl / h - qp + gl
    a23 = -gl
    rc = q0 - ql0
    a32 = -gl
    a33 = cc / h + gl + gk
    rd = ql0 - qk0

    # --- spool with steady flow forces and stick-slip friction ---
    # flow forces close the metering edge they pass: F = -kff (A_pa (ps - pv) - A_at pv)
    kff = p[P_KFF]
    dps = p[P_PS] - pv
    f_ff = -kff * (a_pa * dps - a_at * pv)
    ffx = -kff * ((p[P_WPA] * dps if open_pa > 0.0 else 0.0)
                  + (p[P_WAT] * pv if open_at > 0.0 else 0.0))
    ffp = kff * (a_pa + a_at)
    ms = p[P_MS]
    a11_free = ms / h + p[P_CV] + (p[P_KS] - ffx) * h
    a12 = p[P_AFB] - ffp
    # non-friction force at the start of the step
    f_nf = f_sol - p[P_FS0] - p[P_KS] * x - p[P_AFB] * pv + f_ff
    stuck = s[S_SPSTUCK] > 0.5

    # hypothesis: the spool is held (v = 0) over the step
    vs, dpv, dpc, zd = _tri4(1.0, 0.0, 0.0, a21, a22, a23, rc, a32, a33, a34, rd,
                             a43, a44, re)
    f_req = ms * v / h + f_nf - a12 * dpv  # force friction must supply to hold it
    if stuck and abs(f_req) <= p[P_FSTAT]:
        v_new = 0.0
    else:
        direction = math.copysign(1.0, v) if (not stuck and v != 0.0) else math.copysign(
            1.0, f_req)
        ra = ms * v / h + f_nf - p[P_FC] * direction
        v_new, dpv2, dpc2, zd2 = _tri4(a11_free, a12, ra, a21, a22, a23, rc,
                                       a32, a33, a34, rd, a43, a44, re)
        if v_new * direction <= 0.0:
            # the velocity would reverse within the step: friction brings it to rest
            if abs(f_req) <= p[P_FSTAT]:
                v_new = 0.0
            else:
                direction = math.copysign(1.0, f_req)
                ra = ms * v / h + f_nf - p[P_FC] * direction
                v_new, dpv2, dpc2, zd2 = _tri4(a11_free, a12, ra, a21, a22, a23, rc,
                                               a32, a33, a34, rd, a43, a44, re)
                if v_new * direction <= 0.0:
                    v_new = 0.0
        if v_new != 0.0:
            dpv, dpc, zd = dpv2, dpc2, zd2
    x_new = x + h * v_new
    if x_new <= 0.0:
        x_new = 0.0
        v_new = 0.0
    elif x_new >= p[P_XMAX]:
        x_new = p[P_XMAX]
        v_new = 0.0
    s[S_X] = x_new
    s[S_V] = v_new
    s[S_SPSTUCK] = 1.0 if v_new == 0.0 else 0.0

    pv_new = pv + dpv
    pc_new = pc + dpc
    if pv_new < 0.0:
        pv_new = 0.0
    if pc_new < 0.0:
        pc_new = 0.0
    s[S_PV] = pv_new
    s[S_PC] = pc_new

    # --- piston position and mode (contact is handled exactly by the caller) ---
    z_new = z + h * zd
    if mode == REST:
        z_new = 0.0
        if p[P_AP] * pc_new > p[P_FR0]:
            s[S_PMODE] = FREE
    elif mode == FREE:
        if z_new <= 0.0:
            z_new = 0.0
            s[S_PMODE] = REST
    else:  # engaged
        if z_new < p[P_GAP]:
            s[S_PMODE] = FREE
    s[S_Z] = z_new
    fn = p[P_KCUSH] * (z_new - p[P_GAP]) if z_new > p[P_GAP] else 0.0
    s[S_FN] = fn
    if p[P_HYDRAULICS_ONLY] > 0.5:  # the valve tests of run_hydraulics: no driveline
        s[S_T] += h
        return
    if p[P_GENERAL] > 0.5:
        _driveline(s, p, mux, muy, fn, z_new, h)
        return

    # --- output shaft (rigid, input held): friction, drag, lock-up ---
    win = p[P_WIN]
    wout = s[S_WOUT]
    j = p[P_J]
    t_hold = p[P_TLOAD] + p[P_CLOAD] * win  # torque that holds the output at input speed
    if s[S_STUCK] > 0.5:
        cap = _capacity(p, muy, fn)
        if abs(t_hold) <= cap:
            s[S_TORQUE] = t_hold
            s[S_ALPHA] = 0.0
            s[S_WOUT] = win
            s[S_THOUT] += h * win
            s[S_THIN] += h * win
            s[S_T] += h
            return
        s[S_STUCK] = 0.0
    dw = win - wout
    torque = _slip_torque(p, mux, muy, dw, fn, z_new, math.copysign(1.0, t_hold))
    w_new = (j * wout + h * (torque - p[P_TLOAD])) / (j + h * p[P_CLOAD])
    dw_new = win - w_new
    if fn > 0.0 and dw != 0.0 and dw * dw_new <= 0.0:
        cap = _capacity(p, muy, fn)
        if abs(t_hold) <= cap:
            theta = dw / (dw - dw_new)
            s[S_THOUT] += theta * h * 0.5 * (wout + win) + (1.0 - theta) * h * win
            s[S_WOUT] = win
            s[S_STUCK] = 1.0
            if math.isnan(s[S_TLOCK]):
                s[S_TLOCK] = s[S_T] + theta * h
            s[S_TORQUE] = t_hold
            s[S_ALPHA] = 0.0
            s[S_THIN] += h * win
            s[S_T] += h
            return
    s[S_THOUT] += 0.5 * h * (wout + w_new)
    s[S_WOUT] = w_new
    s[S_TORQUE] = torque
    s[S_ALPHA] = (torque - p[P_TLOAD] - p[P_CLOAD] * w_new) / j
    s[S_THIN] += h * win
    s[S_T] += h


@njit(cache=True)
def _substep(s: np.ndarray, scratch: np.ndarray, p: np.ndarray, mux: np.ndarray,
             muy: np.ndarray, i_cmd: float, h: float) -> None:
    """One sub-step with exact location of the piston-contact event."""
    if s[S_PMODE] != FREE:
        _step(s, p, mux, muy, i_cmd, h)
        return
    scratch[:] = s
    _step(scratch, p, mux, muy, i_cmd, h)
    gap = p[P_GAP]
    z0 = s[S_Z]
    if not scratch[S_Z] > gap or scratch[S_PMODE] != FREE:
        s[:] = scratch
        return
    # contact within this step: find h1 with z(h1) = gap (secant on the step length)
    h1 = h * (gap - z0) / (scratch[S_Z] - z0)
    for _ in range(4):
        scratch[:] = s
        _step(scratch, p, mux, muy, i_cmd, h1)
        dz = scratch[S_Z] - z0
        if dz <= 0.0:
            break
        h_next = h1 * (gap - z0) / dz
        if h_next > h:
            h_next = h
        if abs(h_next - h1) < 1e-12 * h:
            h1 = h_next
            break
        h1 = h_next
    scratch[:] = s
    _step(scratch, p, mux, muy, i_cmd, h1)
    scratch[S_Z] = gap
    scratch[S_PMODE] = ENGAGED
    if math.isnan(scratch[S_TCONTACT]):
        scratch[S_TCONTACT] = scratch[S_T]
    s[:] = scratch
    if h - h1 > 0.0:
        _step(s, p, mux, muy, i_cmd, h - h1)


@njit(cache=True)
def record(s: np.ndarray, row: np.ndarray) -> None:
    """Copy the recorded signals of state ``s`` into ``row`` (indexed by ``O_*``)."""
    row[O_I] = s[S_I]
    row[O_PV] = s[S_PV]
    row[O_PC] = s[S_PC]
    row[O_Z] = s[S_Z]
    row[O_TORQUE] = s[S_TORQUE]
    row[O_WOUT] = s[S_WOUT]
    row[O_ALPHA] = s[S_ALPHA]
    row[O_FN] = s[S_FN]
    row[O_THOUT] = s[S_THOUT]
    row[O_THIN] = s[S_THIN]
    row[O_PSENS] = s[S_PSENS]
    row[O_X] = s[S_X]
    row[O_WIN] = s[S_WIN]
    row[O_WHUB] = s[S_WHUB]
    row[O_TSHAFT] = s[S_TSHAFT]
    row[O_TIN] = s[S_TIN]


@njit(cache=True)
def advance_sample(s: np.ndarray, p: np.ndarray, mux: np.ndarray, muy: np.ndarray,
                   i_cmd: float, n_sub: int) -> None:
    """Advance the state ``s`` by one sensor sample (``n_sub`` sub-steps) at current ``i_cmd``."""
    scratch = np.empty_like(s)
    h = p[P_H]
    for _ in range(n_sub):
        _substep(s, scratch, p, mux, muy, i_cmd, h)
        s[S_PSENS] += (s[S_PV] - s[S_PSENS]) * p[P_SENS_DECAY]


@njit(cache=True)
def run(s: np.ndarray, p: np.ndarray, mux: np.ndarray, muy: np.ndarray,
        i_cmd: np.ndarray, n_sub: int, out: np.ndarray) -> None:
    """Simulate ``len(i_cmd)`` sensor samples with the current commands ``i_cmd`` (A).

    ``out[k]`` receives the signals at sample instant k, before command k acts.
    """
    scratch = np.empty_like(s)
    h = p[P_H]
    for k in range(i_cmd.shape[0]):
        record(s, out[k])
        for _ in range(n_sub):
            _substep(s, scratch, p, mux, muy, i_cmd[k], h)
            s[S_PSENS] += (s[S_PV] - s[S_PSENS]) * p[P_SENS_DECAY]


@njit(cache=True)
def advance_and_record(s: np.ndarray, p: np.ndarray, mux: np.ndarray, muy: np.ndarray,
                       i_cmd: float, n_sub: int, row: np.ndarray) -> None:
    """:func:`advance_sample`, then :func:`record` the new state into ``row`` (one call)."""
    advance_sample(s, p, mux, muy, i_cmd, n_sub)
    record(s, row)


def hydraulics_parameters(params: np.ndarray) -> np.ndarray:
    """A copy of ``params`` for :func:`run_hydraulics`: the driveline is not integrated."""
    q = np.array(params, dtype=float)
    q[P_HYDRAULICS_ONLY] = 1.0
    return q


@njit(cache=True)
def run_hydraulics(s: np.ndarray, p: np.ndarray, mux: np.ndarray, muy: np.ndarray,
                   i_cmd: np.ndarray, n_sub: int, current: np.ndarray,
                   sensor: np.ndarray) -> None:
    """:func:`run` for the valve, the line and the clutch piston only (no driveline).

    ``p`` from :func:`hydraulics_parameters`. The hydraulics never read the driveline's
    state, so the coil current and the pressure-sensor state are bit for bit those of
    :func:`run` with the same commands: ``current[k]`` receives ``S_I`` (A) and
    ``sensor[k]`` ``S_PSENS`` (Pa) at sample instant k, before command k acts.
    """
    scratch = np.empty_like(s)
    h = p[P_H]
    for k in range(i_cmd.shape[0]):
        current[k] = s[S_I]
        sensor[k] = s[S_PSENS]
        for _ in range(n_sub):
            _substep(s, scratch, p, mux, muy, i_cmd[k], h)
            s[S_PSENS] += (s[S_PV] - s[S_PSENS]) * p[P_SENS_DECAY]


@njit(cache=True)
def encoder_mt(theta: np.ndarray, n_before: int, ts: float, dtheta: float, window: int,
               line_err: np.ndarray, tick: float) -> np.ndarray:
    """Speed of an incremental encoder by the M/T method (see ``SimulatedBench``).

    ``theta`` holds the shaft angle (rad, non-decreasing) at the sample instants, the first
    ``n_before`` of them before t = 0. Below about one count per window (a slow shaft) the
    speed is the count over the period between the last two edges, bounded by the time
    since the last edge (the period method). Edges sit at ``(c + line_err[c % n]) dtheta``; their
    times are interpolated linearly within a sample interval and quantised to ``tick``.
    Returns the speed (rad/s) at each of the samples after the first ``n_before``.
    """
    n_tot = theta.shape[0]
    n_lines = line_err.shape[0]
    # edge times (upper bound on their number from the angle travelled)
    n_max = int((theta[n_tot - 1] - theta[0]) / dtheta) + 3
    t_edge = np.empty(n_max)
    m = 0
    c = int(math.floor(theta[0] / dtheta)) + 1
    for k in range(n_tot - 1):
        a0 = theta[k]
        a1 = theta[k + 1]
        while True:
            ang = (c + line_err[c % n_lines]) * dtheta
            if ang > a1 or m >= n_max:
                break
            if ang >= a0:
                frac = (ang - a0) / (a1 - a0) if a1 > a0 else 0.0
                t = ((k - n_before) + frac) * ts
                t_edge[m] = round(t / tick) * tick
                m += 1
            c += 1
    out = np.zeros(n_tot - n_before)
    lo = 0
    hi = 0
    for k in range(n_tot - n_before):
        t_now = k * ts
        while hi < m and t_edge[hi] <= t_now:
            hi += 1
        while lo < hi and t_edge[lo] <= t_now - window * ts:
            lo += 1
        count = hi - lo
        if count >= 2:
            span = t_edge[hi - 1] - t_edge[lo]
            if span > 0.0:
                out[k] = (count - 1) * dtheta / span
        elif hi >= 2:
            # slow shaft, fewer than two edges in the window: period method on the last two
            # edges, bounded by the time elapsed since the last one
            period = max(t_edge[hi - 1] - t_edge[hi - 2], t_now - t_edge[hi - 1])
            if period > 0.0:
                out[k] = dtheta / period
    return out


@njit(cache=True)
def tooth_wheel_period(theta: np.ndarray, n_before: int, ts: float, pitch: float,
                       edge_err: np.ndarray, tick: float, timeout: float) -> np.ndarray:
    """Speed of a tooth wheel by period timing (see ``SimulatedBench``).

    ``theta`` holds the shaft angle (rad, non-decreasing) at the sample instants, the first
    ``n_before`` of them before t = 0. Tooth edges sit at ``(c + edge_err[c % n]) pitch``;
    their times are interpolated linearly within a sample interval and quantised to
    ``tick``. The speed is the nominal pitch over the time between the last two edges,
    held until the next edge; zero before two edges and once ``timeout`` has passed
    without an edge. Returns the speed (rad/s) at each sample after the first ``n_before``.
    """
    n_tot = theta.shape[0]
    n_teeth = edge_err.shape[0]
    n_max = int((theta[n_tot - 1] - theta[0]) / pitch) + 3
    t_edge = np.empty(n_max)
    m = 0
    c = int(math.floor(theta[0] / pitch)) - 1
    for k in range(n_tot - 1):
        a0 = theta[k]
        a1 = theta[k + 1]
        while m < n_max:
            ang = (c + edge_err[c % n_teeth]) * pitch
            if ang > a1:
                break
            if ang > a0:
                frac = (ang - a0) / (a1 - a0)
                t_edge[m] = round(((k - n_before) + frac) * ts / tick) * tick
                m += 1
            c += 1
    out = np.zeros(n_tot - n_before)
    hi = 0
    for k in range(n_tot - n_before):
        t_now = k * ts
        while hi < m and t_edge[hi] <= t_now:
            hi += 1
        if hi >= 2 and t_now - t_edge[hi - 1] <= timeout:
            period = t_edge[hi - 1] - t_edge[hi - 2]
            if period > 0.0:
                out[k] = pitch / period
    return out


# ---- a pressure-commanded engagement in one call ---------------------------------------
LOOP_STEP_SIGNATURE = types.float64(types.float64[::1], types.float64[::1], types.float64,
                                    types.float64, types.float64, types.float64)
"""Signature of a compiled pressure-loop step, ``step(state, params, target_bar, measured_bar,
dt_s, aux) -> current_a``: the optional ``compiled_step`` hook of
:class:`plant.interface.PressureLoop` (float64 arrays, C-contiguous; bar, s, A)."""

_PRESSURE_LOOP_SIGNATURE = types.Tuple((types.int64, types.float64))(
    types.float64[::1], types.float64[::1], types.float64[::1], types.float64[::1],
    types.int64, types.float64[:, ::1], types.float64[::1], types.float64[::1],
    types.float64, types.float64, types.float64, types.float64,
    types.FunctionType(LOOP_STEP_SIGNATURE), types.float64[::1], types.float64[::1],
    types.float64, types.float64, types.float64[::1], types.float64, types.int64,
    types.float64, types.float64[::1])


def loop_step_compiles(function: object) -> bool:
    """Whether ``function`` can be the ``function`` of a compiled pressure-loop step.

    Parameters
    ----------
    function : object
        The candidate, e.g. the ``function`` of a loop's ``compiled_step`` hook.

    Returns
    -------
    bool
        True for a numba-compiled function that compiles for :data:`LOOP_STEP_SIGNATURE`
        and returns a float64 (current, A) there. It is compiled for the signature if it is
        not yet (a typing error gives False); afterwards this is a dictionary look-up.
    """
    if not is_jitted(function):
        return False
    cres = function.overloads.get(LOOP_STEP_SIGNATURE.args)  # type: ignore[attr-defined]
    if cres is None:
        try:
            cres = function.get_compile_result(LOOP_STEP_SIGNATURE)  # type: ignore[attr-defined]
        except Exception:  # noqa: BLE001 - a typing error of the loop's own code
            return False
    return cres.signature.return_type == types.float64


def _run_pressure_loop(s: np.ndarray, p: np.ndarray, mux: np.ndarray, muy: np.ndarray,
                       n_sub: int, out: np.ndarray, targets: np.ndarray, noise: np.ndarray,
                       resolution: float, sensor_lo: float, sensor_hi: float, i_max: float,
                       step: Callable[..., float], loop_state: np.ndarray,
                       loop_params: np.ndarray, aux: float, loop_max: float, held: np.ndarray,
                       dt: float, k0: int, current: float, p_meas: np.ndarray
                       ) -> tuple[int, float]:  # pragma: no cover - compiled
    """The body of :func:`pressure_loop_kernel` (see there)."""
    n = targets.shape[0]
    backup = np.empty_like(loop_state)
    for k in range(k0, n):
        # the pressure sensor (SimulatedBench._pressure_sample, bit for bit)
        pb = out[k, O_PSENS] * 1e-5 + noise[k]
        if resolution > 0.0:
            q = pb / resolution
            r = np.rint(q)  # round half to even, as Python's round() and np.round
            if math.isfinite(q) and r == 0.0:
                r = math.copysign(0.0, q)
            pb = r * resolution
        pb = sensor_lo if pb < sensor_lo else (sensor_hi if pb > sensor_hi else pb)
        p_meas[k] = pb
        target = targets[k]
        if not (math.isfinite(target) and math.isfinite(dt) and dt > 0.0
                and math.isfinite(pb)):
            return k, current  # the loop holds: its own step() takes this sample
        backup[:] = loop_state
        u = step(loop_state, loop_params, target, pb, dt, aux)
        if not math.isfinite(u):
            loop_state[:] = backup  # as before the step: step() takes this sample
            return k, current
        u = 0.0 if u < 0.0 else (loop_max if u > loop_max else u)  # the loop's clamp
        held[0] = u
        c = 0.0 if 0.0 > u else u  # the bench's min(max(c, 0.0), i_max)
        current = i_max if i_max < c else c
        if k + 1 < n:
            advance_and_record(s, p, mux, muy, current, n_sub, out[k + 1])
        else:
            advance_sample(s, p, mux, muy, current, n_sub)
    return n, current


@functools.cache
def pressure_loop_kernel() -> Callable[..., tuple[int, float]]:
    """The compiled pressure-commanded engagement: sensor, inner loop and plant, per sample.

    Returns
    -------
    callable
        ``run(s, p, mux, muy, n_sub, out, targets, noise, resolution, sensor_lo, sensor_hi,
        i_max, step, loop_state, loop_params, aux, loop_max, held, dt, k0, current, p_meas)
        -> (k, current)``, compiled on first use (or read from numba's cache), for one
        signature. It runs the samples ``k0..n-1`` (``n = len(targets)``) of
        :meth:`plant.bench.SimulatedBench.engage` with ``kind="pressure"``, bit for bit its
        Python loop. At sample k: the pressure sensor (``out[k, O_PSENS]`` in Pa plus
        ``noise[k]`` in bar, quantised to ``resolution`` and clipped to
        ``sensor_lo..sensor_hi``, bar) into ``p_meas[k]``; the loop's compiled ``step``
        (:data:`LOOP_STEP_SIGNATURE`) on ``loop_state`` and ``loop_params`` with the target
        ``targets[k]`` (bar), ``dt`` (s) and ``aux``, its result clamped to
        ``0..loop_max`` (A) and kept in ``held[0]``, then clamped to ``0..i_max`` as the
        valve current (A); then :func:`advance_and_record` (``n_sub`` sub-steps) into
        ``out[k + 1]`` (:func:`advance_sample` at the last sample). ``current`` is the
        current of the sample before ``k0`` (A). Returns ``(n, current)`` when done, or
        ``(k, current)`` at the first sample k at which the loop must hold (a non-finite
        input or result): ``p_meas[k]`` is set, ``loop_state`` is as before the step, and
        the caller runs that sample through the loop's ``step()``.

    Notes
    -----
    ``step`` is a first-class function argument (``numba.types.FunctionType``), called
    through its address: one compiled and cached version serves every loop, and a change of
    the loop's code cannot leave a stale copy in this function's cache (numba stamps a
    cache entry with its own source file only). A jitted function passed as a plain
    dispatcher argument would be typed by its identity instead: a new compilation, and a
    new cache entry, in every process. Passing it costs about 0.1 ms per call.
    """
    return njit(_PRESSURE_LOOP_SIGNATURE, cache=True)(_run_pressure_loop)
