"""The homotopy solve of the identification (the paper's eq. (obj); Bonilla et al. 2010).

Unknowns.  Each segment's stiffness and a common damping (``damping='per_point'``: one per inner
point), optimized as ``theta = theta0 * exp(z)``: IPOPT sees unit-scaled, sign-free variables.
``theta0`` is the equation-error least-squares estimate of
:mod:`cableplan.identify.initial_guess`.  Rest lengths are given, or the mean measured segment
lengths (as in the paper).

Cost::

    f(z; lam) = 1/lam * E_free / E_free(z0)  +  1/(1 - lam) * E_aux / E_aux(z0)

``E_free``: squared error between the measurements and the free-running estimate (simulated from
a measured state); ``E_aux``: the same for the auxiliary estimate restarted at every step from the
previous measured state (one-step prediction, nearly affine in theta).  Each term is normalized by
its value at the initial guess so that ``lam`` alone sets their balance.  ``lam`` decreases over
warm-started IPOPT solves (0.9, 0.5, 0.1, 0.01): the first are dominated by the well-posed
one-step error, the last by the simulation error.  The weight W: positions, plus segment lengths
(``length_weight``; a measured length is the direct observation of a spring's stretch, which
carries the stiffness), plus optionally velocities (measured velocities are Savitzky-Golay
derivatives; measured best without them in the free-running term).

Windows.  A lightly damped cable moved by hand can be chaotic (measured with the exact model and
parameters on a vigorous record: a free run drifts from 0.03 mm to 25 cm after ~25 s from the
integrator's truncation error alone), and its fast spring modes make the simulation error
oscillate in the stiffness (local minima a few % apart).  The free-running estimate is therefore
restarted every ``window`` s (default 0.5 s; None = one run over the record, as in the paper),
and in the last solve each window's initial state is estimated with the parameters
(``fit_initial_states``; measured states from a Savitzky-Golay fit are the starting values).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ProblemError
from .data import IdentificationData
from .defaults import DEFAULTS
from .freerun import run_windows
from .hessian import fd_hessian
from .initial_guess import equation_error_guess
from .prepare import Prepared, mean_lengths, measured_state, prepare, window_inputs, window_starts
from .results import IdentificationResult
from .step import rk4_step, step_constants
from .uncertainty import parameter_stderr

__all__ = ["identify"]

log = logging.getLogger("cableplan.identify")
log.addHandler(logging.NullHandler())

_GOOD = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
_BZ, _BD = 8.0, 1e3    # theta within e^{+-8} (x 3000) of the initial guess; d: 1 m, 10 m/s


def identify(data: IdentificationData, masses, rest_lengths=None, *, gravity: float = 9.81,
             init=None, lambdas=DEFAULTS["lambdas"], window=DEFAULTS["window"],
             substeps: int = DEFAULTS["substeps"], damping: str = DEFAULTS["damping"],
             hessian: str = DEFAULTS["hessian"], input_cutoff=DEFAULTS["input_cutoff"],
             sg_window: float = DEFAULTS["sg_window"],
             velocity_weight: float = DEFAULTS["velocity_weight"],
             aux_velocity_weight: float = DEFAULTS["aux_velocity_weight"],
             length_weight: float = DEFAULTS["length_weight"],
             fit_initial_states: bool = DEFAULTS["fit_initial_states"],
             max_gap: float = DEFAULTS["max_gap"], max_iter: int = DEFAULTS["max_iter"],
             tol: float = DEFAULTS["tol"], stage_tol: float = DEFAULTS["stage_tol"],
             threads: int = DEFAULTS["threads"],
             compile: bool = DEFAULTS["compile"], rate: float | None = None,
             verbose: bool = False) -> IdentificationResult:
    """Estimate each segment's stiffness and the damping from recorded positions.

    Parameters
    ----------
    data : the recorded positions (:func:`read_data`, or ``SyntheticRecord.to_data()``).
    masses : (n,) kg, or one number for every point.
    rest_lengths : (n-1,) m, or None: the mean measured segment lengths (as in the paper).
    gravity : m/s^2.
    init : None (equation-error least squares on the smoothed data: the model is linear in the
        parameters) or ``(stiffness, damping)``.
    lambdas : the homotopy schedule, values in (0, 1); one warm-started IPOPT solve each.
    window : s between restarts of the free-running estimate from the measured state (None:
        never, as in the paper).
    substeps : RK4 steps per sample interval.
    damping : 'common' (one c for every point, as in the paper) or 'per_point' (one per inner
        point; the end points' damping does not act on the inner points).
    hessian : 'exact' (forward differences of the exact adjoint gradient, evaluated in
        parallel), 'mixed' (exact in theta, Gauss-Newton J^T J in the windows' initial
        states, J by forward differences of the residuals), 'limited-memory' (IPOPT's L-BFGS) or 'ad' (CasADi's forward-over-reverse Hessian; uses
        the uncompiled model).
    input_cutoff : Hz of the zero-phase low-pass filter (Butterworth, order 4, forward-backward)
        of the end positions; 'auto' picks twice the highest frequency whose power stands 20 dB
        above the noise floor; None: no filter.
    sg_window : s, Savitzky-Golay window (cubic) for the measured states' velocities.
    velocity_weight, aux_velocity_weight : s; the weight W of eq. (obj): a velocity error of
        1 m/s counts as a position error of this many m, in the free-running and the auxiliary
        term.  Measured velocities are Savitzky-Golay derivatives of noisy positions; the
        default 0 in the free-running term was measured best.
    max_gap : s; an end point's dropout longer than this cuts the record (windows restart after).
    max_iter, tol : IPOPT, per solve.
    threads : parallel evaluation (CasADi map 'thread') of windows, steps and Hessian columns.
    compile : compile the RK4 step to C (cached); False: CasADi's virtual machine.
    rate : Hz of the uniform grid (default: the data's median rate).

    Returns
    -------
    IdentificationResult
    """
    t_start = time.perf_counter()
    n = data.n
    if n < 3:
        raise ProblemError("cable.points", "at least 3 points (two ends and an inner point)", n)
    masses = np.broadcast_to(np.asarray(masses, float), (n,)).copy()
    lambdas = _check_options(damping, hessian, lambdas, substeps, window)
    substeps = int(substeps)
    threads = max(int(threads), 1)
    n_damp = 1 if damping == "common" else n - 2

    prep = prepare(data, substeps, input_cutoff, sg_window, max_gap, rate)
    rest, rest_source = _rest_lengths(prep, rest_lengths, n)
    q = step_constants(rest, masses, gravity, prep.dt)
    k0, c0, init_source = _initial_theta(prep, masses, rest, gravity, n_damp, init)
    theta0 = np.concatenate([k0, c0])
    step = rk4_step(n, substeps, n_damp, compile and hessian != "ad")
    wd = _window_data(prep, window_starts(prep, window), velocity_weight, length_weight)
    hom = _Homotopy(prep, step, q, theta0, wd, substeps, length_weight, aux_velocity_weight,
                    threads, data.source)
    zk, dk, stages = hom.run(lambdas, fit_initial_states, tol, stage_tol, hessian, max_iter,
                             verbose)

    success = stages[-1]["status"] in _GOOD
    theta_hat = theta0 * np.exp(zk)
    if np.any(np.abs(zk) > _BZ - 1e-3):
        success = False
        stages[-1]["status"] += " (a parameter at its bound: x3000 from the initial guess)"
    nd = hom.nx if fit_initial_states else 0
    X0_hat = wd.X0m + (hom.xscale[:, None] * dk.reshape(wd.nw, hom.nx).T if nd else 0)
    solve_time = time.perf_counter() - t_start

    fitted, free, errors = _fit_quality(prep, step, q, wd, hom.mapped, X0_hat, theta_hat,
                                        window)
    try:
        stderr = parameter_stderr(hom.win_res, wd.data, hom.mapped, theta0, zk, X0_hat,
                                  hom.xscale, nd, wd.nw, wd.L, prep.dt)
    except np.linalg.LinAlgError:  # pragma: no cover - singular (an unexcited record)
        stderr = None

    k_hat, c_hat = theta_hat[:n - 1], theta_hat[n - 1:]
    damping_pp = np.empty(n)
    damping_pp[1:-1] = c_hat if n_damp > 1 else c_hat[0]
    damping_pp[0] = damping_pp[-1] = float(np.mean(damping_pp[1:-1]))
    options = dict(lambdas=list(lambdas), window=window, windows=wd.nw,
                   window_samples=wd.L, substeps=substeps, damping=damping, hessian=hessian,
                   input_cutoff=prep.cutoff, sg_window=sg_window,
                   fit_initial_states=bool(fit_initial_states),
                   length_weight=length_weight,
                   velocity_weight=velocity_weight, aux_velocity_weight=aux_velocity_weight,
                   max_gap=max_gap, rate=1.0 / prep.dt, resampled=bool(prep.grid.resampled),
                   compiled=step.class_name() == "External" if hasattr(step, "class_name")
                   else None, samples=int(len(prep.t)),
                   duration_s=float(prep.t[-1] - prep.t[0]),
                   unmeasured_samples=int((prep.w == 0).sum()))
    return IdentificationResult(
        success=bool(success), status=stages[-1]["status"], cost=stages[-1]["cost"],
        stiffness=k_hat, damping=float(c_hat[0]) if n_damp == 1 else c_hat,
        damping_per_point=damping_pp, rest_lengths=rest, rest_length_source=rest_source,
        masses=masses, gravity=gravity, stderr=stderr, fit_error=errors["fit_error"],
        fit_error_max=errors["fit_error_max"], free_run_error=errors["free_run_error"],
        stages=stages,
        initial={"source": init_source, "stiffness": k0.tolist(), "damping": c0.tolist()},
        options=options, solve_time_s=solve_time, t=prep.t, measured=prep.P, fitted=fitted,
        free_run=free, weights=prep.w, n=n, source=data.source)


def _fit_quality(prep: Prepared, step, q, wd: _WindowData, mapped, X0_hat, theta_hat, window):
    """The fitted model against the record.

    Returns ``(fitted, free, errors)``: ``fitted`` (N, ni, 3) m the free run of every window from
    its fitted initial state (NaN where no window covers); ``free`` (N, ni, 3) m one free run
    over the whole record from the first window's state; ``errors`` {``fit_error``,
    ``fit_error_max``, ``free_run_error``: (ni,) m mean / max / mean position error per inner
    point over the measured samples}.
    """
    N, n = prep.P.shape[:2]
    ni = n - 2
    starts, L = wd.starts, wd.L
    sim_all = mapped(step.mapaccum("window", L), wd.nw)
    Xfit = np.array(sim_all(X0_hat, wd.data[0], theta_hat, q))
    fitted = np.full((N, ni, 3), np.nan)
    for j, s in enumerate(starts):
        e = min(s + L, N - 1)
        fitted[s] = X0_hat[:3 * ni, j].reshape(ni, 3)
        fitted[s + 1:e + 1] = Xfit[:3 * ni, j * L:j * L + e - s].T.reshape(-1, ni, 3)
    wmask = prep.w > 0
    err = np.linalg.norm(fitted - prep.P[:, 1:-1], axis=-1)
    err_ok = np.where(wmask & np.isfinite(err), err, np.nan)
    with np.errstate(all="ignore"):
        fit_error = np.nanmean(err_ok, axis=0)
        fit_error_max = np.nanmax(err_ok, axis=0)
    if wd.nw == 1 and window is None:
        free = fitted
    else:
        free = run_windows(step, prep, window_starts(prep, None), theta_hat, q,
                           x0={starts[0]: X0_hat[:, 0]})
    ferr = np.where(wmask, np.linalg.norm(free - prep.P[:, 1:-1], axis=-1), np.nan)
    with np.errstate(all="ignore"):
        free_run_error = np.nanmean(ferr, axis=0)
    return fitted, free, {"fit_error": fit_error, "fit_error_max": fit_error_max,
                          "free_run_error": free_run_error}


def _check_options(damping, hessian, lambdas, substeps, window) -> tuple:
    """The homotopy schedule as a tuple of floats; ProblemError naming a bad option."""
    if damping not in ("common", "per_point"):
        raise ProblemError("damping", "'common' or 'per_point'", damping)
    if hessian not in ("mixed", "exact", "limited-memory", "ad"):
        raise ProblemError("hessian", "'mixed', 'exact', 'limited-memory' or 'ad'", hessian)
    lambdas = tuple(float(v) for v in lambdas)
    if not lambdas or any(not 0 < v < 1 for v in lambdas):
        raise ProblemError("lambdas", "values in (0, 1)", list(lambdas))
    if int(substeps) < 1:
        raise ProblemError("substeps", "an integer >= 1", substeps)
    if window is not None and not window > 0:
        raise ProblemError("window", "a positive number of seconds or None", window)
    return lambdas


def _rest_lengths(prep: Prepared, rest_lengths, n: int):
    """((n-1,) m rest lengths, their source): as given, or the mean measured segment lengths
    over the samples where every point was seen."""
    if rest_lengths is None:
        ok = prep.grid.seen.all(axis=1)
        return mean_lengths(prep.P[ok]), "data mean"
    return np.broadcast_to(np.asarray(rest_lengths, float), (n - 1,)).copy(), "config"


def _initial_theta(prep: Prepared, masses, rest, gravity, n_damp: int, init):
    """(k0 (n-1,) N/m, c0 (n_damp,) N s/m, source) of the initial guess: the equation-error fit
    (``init`` None) or ``init = (stiffness, damping)``; the damping is floored at c/m = 0.1/s
    (an equation-error fit may return 0)."""
    n = masses.size
    if init is None:
        k0, c0 = equation_error_guess(prep, masses, rest, gravity, n_damp)
        source = "equation error"
    else:
        k0 = np.broadcast_to(np.asarray(init[0], float), (n - 1,)).copy()
        c_in = np.atleast_1d(np.asarray(init[1], float))
        c_in = c_in[1:-1] if c_in.size == n and n_damp != n else c_in
        c0 = np.full(n_damp, float(np.mean(c_in))) if c_in.size != n_damp else c_in.copy()
        source = "given"
        if np.any(~(k0 > 0)) or np.any(~(c0 >= 0)):
            raise ProblemError("init", "positive stiffness and non-negative damping")
    c0 = np.maximum(c0, 0.1 * float(np.mean(masses[1:-1])))
    return k0, c0, source


@dataclass
class _WindowData:
    """The free-running estimate's data, one block of ``L`` samples per window side by side.

    ``X0m`` (6 ni, nw) measured initial states; ``data`` = [U (6 (2M+1), L nw) inputs, T (nrow,
    L nw) targets, W (nrow, L nw) square-root weights, Lm (n-1, L nw) measured segment lengths
    (noise-bias corrected), Wl (n-1, L nw) their weights]; ``nrow`` = 3 ni (positions) or 6 ni
    (with velocities)."""

    starts: list
    L: int
    X0m: np.ndarray
    data: list
    nrow: int

    @property
    def nw(self) -> int:
        return len(self.starts)


def _window_data(prep: Prepared, windows, velocity_weight: float,
                 length_weight: float) -> _WindowData:
    """Targets and weights of every window (see :class:`_WindowData`)."""
    starts, L = windows
    N, n = prep.P.shape[:2]
    ni = n - 2
    nw = len(starts)
    X0m = np.stack([measured_state(prep, s) for s in starts], axis=1)            # (nx, nw)
    Uw = np.concatenate([window_inputs(prep, s, L) for s in starts], axis=0).T   # (nu, L nw)
    nrow = 6 * ni if velocity_weight > 0 else 3 * ni
    T = np.zeros((nrow, L * nw))
    W = np.zeros((nrow, L * nw))                 # square roots of the weights
    Lm = np.zeros((n - 1, L * nw))
    Wl = np.zeros((n - 1, L * nw))
    seen_all = prep.grid.seen & ~prep.input_gap[:, None]
    for j, s in enumerate(starts):
        idx = np.arange(s + 1, s + L + 1)
        inside = idx <= N - 1
        ii = np.minimum(idx, N - 1)
        cols = slice(j * L, (j + 1) * L)
        wp = np.repeat(prep.w[ii], 3, axis=1) * inside[:, None]
        tg = [prep.P[ii, 1:-1].reshape(L, -1)]
        wt = [wp]
        if velocity_weight > 0:
            tg.append(prep.Vs[ii, 1:-1].reshape(L, -1))
            wt.append(wp * velocity_weight)
        T[:, cols] = np.hstack(tg).T
        W[:, cols] = np.hstack(wt).T
        if length_weight > 0:
            Lraw = np.linalg.norm(np.diff(prep.P[ii], axis=1), axis=-1)
            # E|d + n| = |d| + 2 sigma^2 / |d| for independent noise of sigma on each point
            Lm[:, cols] = (Lraw - 2 * prep.noise ** 2 / np.maximum(Lraw, 1e-9)).T
            ok = (seen_all[ii, 1:] & seen_all[ii, :-1]) & inside[:, None]
            Wl[:, cols] = ok.T * length_weight
    return _WindowData(starts, L, X0m, [Uw, T, W, Lm, Wl], nrow)


def _window_residuals(step, q, n: int, nth: int, L: int, nrow: int, substeps: int,
                      length_weight: float):
    """One window's weighted residuals as a CasADi Function of (theta, x0, U, T, W, Lm, Wl):
    positions (and velocities) of the free run against the targets, then segment lengths."""
    import casadi as ca

    ni = n - 2
    nx = 6 * ni
    nu = 6 * (2 * substeps + 1)
    th_s = ca.MX.sym("theta", nth)
    x0_s = ca.MX.sym("x0", nx)
    U_s = ca.MX.sym("U", nu, L)
    T_s = ca.MX.sym("T", nrow, L)
    W_s = ca.MX.sym("W", nrow, L)
    Lm_s = ca.MX.sym("Lm", n - 1, L)
    Wl_s = ca.MX.sym("Wl", n - 1, L)
    X = step.mapaccum("window", L)(x0_s, U_s, th_s, q)
    R = (X[:nrow, :] - T_s) * W_s
    if length_weight > 0:
        # segment lengths of the estimate; the ends are the (filtered) inputs at the sample times
        e0 = 6 * 2 * substeps
        pts = ca.vertcat(U_s[e0:e0 + 3, :], X[:3 * ni, :], U_s[e0 + 3:e0 + 6, :])
        Lh = ca.vertcat(*[ca.sqrt(ca.sum1((pts[3 * k + 3:3 * k + 6, :]
                                           - pts[3 * k:3 * k + 3, :]) ** 2))
                          for k in range(n - 1)])
        R = ca.vertcat(R, (Lh - Lm_s) * Wl_s)
    win_in = [th_s, x0_s, U_s, T_s, W_s, Lm_s, Wl_s]
    return ca.Function("window_residuals", win_in, [R])


class _Homotopy:
    """The two cost terms of the homotopy as CasADi expressions of ``z`` (theta = theta0 exp(z))
    and the scaled initial-state corrections ``d``, normalized at the initial guess, and the
    warm-started IPOPT solves over the schedule of lambdas."""

    def __init__(self, prep: Prepared, step, q, theta0, wd: _WindowData, substeps: int,
                 length_weight: float, aux_velocity_weight: float, threads: int, source):
        import casadi as ca

        n = prep.P.shape[1]
        ni = n - 2
        self.n, self.nth, self.nx, self.threads = n, theta0.size, 6 * ni, threads
        self.theta0, self.wd = theta0, wd
        self.win_res = _window_residuals(step, q, n, self.nth, wd.L, wd.nrow, substeps,
                                         length_weight)
        # decision variables: z = log(theta / theta0), d = scaled initial-state corrections
        self.xscale = np.concatenate([np.full(3 * ni, 1e-3), np.full(3 * ni, 1e-2)])  # m, m/s
        self.z = ca.MX.sym("z", self.nth)
        self.lam = ca.MX.sym("lam")
        self.theta = theta0 * ca.exp(self.z)
        self.win_map = self.mapped(self.win_res, wd.nw)
        self.r_aux = self._aux_residuals(prep, step, q, aux_velocity_weight, source)
        res0 = ca.Function("residuals", [self.z],
                           [ca.vec(self.win_map(self.theta, wd.X0m, *wd.data)), self.r_aux])
        rf0, ra0 = (np.array(v).ravel() for v in res0(np.zeros(self.nth)))
        if not (np.all(np.isfinite(rf0)) and np.all(np.isfinite(ra0))):
            raise ProblemError(source or "data", "a record the model can follow from the "
                               "initial guess (the simulation is not finite)")
        self.Ef0 = max(float(rf0 @ rf0), 1e-300)
        self.Ea0 = max(float(ra0 @ ra0), 1e-300)
        self._solvers = {}

    def mapped(self, fun, count):
        """``fun`` mapped over ``count`` columns (in threads when more than one)."""
        if count == 1:
            return fun
        return fun.map(count, "thread", self.threads) if self.threads > 1 else fun.map(count)

    def _aux_residuals(self, prep: Prepared, step, q, aux_velocity_weight: float, source):
        """The auxiliary estimate's weighted residuals: one step from each measured state whose
        successor is measured too."""
        import casadi as ca

        k_aux = np.flatnonzero(prep.ok_state[:-1] & prep.ok_state[1:])
        if k_aux.size == 0:
            raise ProblemError(source or "data", "two consecutive samples with every point")
        Xa0 = np.stack([measured_state(prep, i) for i in k_aux], axis=1)
        Xa1 = np.stack([measured_state(prep, i + 1) for i in k_aux], axis=1)
        wa = np.repeat(prep.w[k_aux + 1], 3, axis=1)
        wa = np.hstack([wa, wa * aux_velocity_weight]).T
        Xc = self.mapped(step, len(k_aux))(Xa0, prep.U[k_aux].T, self.theta, q)
        return ca.vec((Xc - Xa1) * wa)

    def solver(self, nd: int, stage_tol: float, hessian: str, max_iter: int, verbose: bool):
        """IPOPT for theta alone (nd = 0) or theta and every window's initial state (nd = nx)."""
        import casadi as ca

        key = (nd, stage_tol)
        if key in self._solvers:
            return self._solvers[key]
        wd, nw = self.wd, self.wd.nw
        dvar = ca.MX.sym("d", nd * nw)
        X0 = wd.X0m + (self.xscale[:, None] * ca.reshape(dvar, self.nx, nw) if nd else 0)
        r_free = ca.vec(self.win_map(self.theta, X0, *wd.data))
        f = (ca.sumsqr(r_free) / (self.lam * self.Ef0)
             + ca.sumsqr(self.r_aux) / ((1 - self.lam) * self.Ea0))
        opts = {"ipopt.print_level": 5 if verbose else 0, "print_time": False,
                "show_eval_warnings": bool(verbose),
                "ipopt.max_iter": int(max_iter), "ipopt.tol": stage_tol, "ipopt.sb": "yes"}
        if hessian in ("exact", "mixed"):
            opts["hess_lag"] = fd_hessian(self.win_res, wd.data, self.mapped, wd.X0m,
                                          self.xscale, self.theta0, self.nth, nd, nw,
                                          self.r_aux, self.z, self.Ef0, self.Ea0,
                                          mixed=hessian == "mixed")
        elif hessian == "limited-memory":
            opts["ipopt.hessian_approximation"] = "limited-memory"
        self._solvers[key] = ca.nlpsol("identify", "ipopt",
                                       {"x": ca.vertcat(self.z, dvar), "p": self.lam, "f": f},
                                       opts)
        return self._solvers[key]

    def run(self, lambdas, fit_initial_states: bool, tol: float, stage_tol: float,
            hessian: str, max_iter: int, verbose: bool):
        """One warm-started solve per lambda (the initial states join in the last when
        ``fit_initial_states``).  Returns (z (nth,), d (nx nw,), stages)."""
        nth, nw = self.nth, self.wd.nw
        n1 = self.n - 1
        zk = np.zeros(nth)
        dk = np.zeros(self.nx * nw)
        stages = []
        for si, lv in enumerate(lambdas):
            last = si == len(lambdas) - 1
            nd = self.nx if fit_initial_states and last else 0
            solver = self.solver(nd, tol if last else max(tol, stage_tol), hessian, max_iter,
                                 verbose)
            x0v = np.concatenate([zk, dk[:nd * nw]])
            lbx = np.concatenate([np.full(nth, -_BZ), np.full(nd * nw, -_BD)])
            t0 = time.perf_counter()
            sol = solver(x0=x0v, p=lv, lbx=lbx, ubx=-lbx)
            st = solver.stats()
            log.debug("identify timing: %s", {k: round(v, 3) for k, v in st.items()
                                              if k.startswith("t_wall")})
            xk = np.array(sol["x"]).ravel()
            zk = xk[:nth]
            if nd:
                dk = xk[nth:]
            th_k = self.theta0 * np.exp(zk)
            stages.append({"lambda": lv, "iterations": int(st.get("iter_count", -1)),
                           "initial_states": bool(nd),
                           "cost": float(sol["f"]), "status": st.get("return_status", "?"),
                           "time_s": round(time.perf_counter() - t0, 3),
                           "stiffness": th_k[:n1].tolist(), "damping": th_k[n1:].tolist()})
            log.info("lambda %.3g: %s, %d iterations", lv, stages[-1]["status"],
                     stages[-1]["iterations"])
        return zk, dk, stages
