"""Compiled steps of the filter (12) and the smoother (13) of :mod:`estimator.estimation.kalman`.

The two entry points run the whole per-step loop of :func:`~estimator.estimation.kalman.ekf`
and :func:`~estimator.estimation.kalman.smooth` in compiled code: the step map F_n and its
Jacobian by the models' own RKMK4 step (:func:`estimator.dynamics.models._step`, the code
:func:`~estimator.dynamics.models.flow` runs), then the prediction, the innovation, the NIS
gate, the Joseph update and the attitude reset (12), or the gain D_n, the correction and Q_n
(13), with the same formulas in the same order as the Python loop, which stays the reference
(``reference=True``; docs/kalman.md, *Compiled steps*). A step the kernels do not handle (an
innovation covariance whose determinant is not a finite nonzero float, a matrix M of (13)
that is not positive definite, an attitude difference within 0.01 rad of π) ends the kernel
there, and the Python loop takes over from that step, so both paths agree on every input.

Two ways to run them, as the models' kernels (docs/ARCHITECTURE.md, *Compiled kernels*): a
CPython extension that ``replay.aot`` builds at install, named after :func:`source_digest`
(this module's, the models' and the constants' source: the models' step is compiled into it),
imported without numba; or numba at run time with its on-disk cache. The entry points carry
the models' digest in their closure, which numba's cache key includes, so a cached compilation
never outlives a change to the models' step it inlines.
"""

from __future__ import annotations

import importlib
import math
import os
import types
from collections.abc import Callable
from typing import Any

import numpy as np

from estimator.dynamics import kernel_build, models

#: Prefix of the ahead-of-time build's module name (the rest is :func:`source_digest`).
AOT_PREFIX = "_flight_replay_kalman_"
#: The models' kernels the steps call (with those they call in turn).
_MODEL_KERNELS = ("_step", "_rz", "_eye", "_copy", "_mm")


def source_digest() -> str:
    """Digest of this module's, the models' and the constants' source, the numpy and the
    Python version: the name of the ahead-of-time build of this source."""
    return kernel_build.digest_of((__name__, *kernel_build.SOURCES))


def _ahead_of_time() -> Any:
    """The ahead-of-time build of this source, or None (not built, or ``models.JIT_ENV``)."""
    if os.environ.get(models.JIT_ENV):
        return None
    try:
        return importlib.import_module(AOT_PREFIX + source_digest())
    except ImportError:
        return None


def _numba_copies(module: types.ModuleType, roots: tuple[str, ...]) -> types.SimpleNamespace:
    """numba compilations of ``module``'s kernels ``roots`` and of the functions they call, for
    a module that loaded its own ahead-of-time build (its kernels are then plain Python): each
    a copy of the function whose globals resolve its callees to the copies."""
    from numba import njit

    compile_helper = njit(no_cpython_wrapper=True, no_cfunc_wrapper=True)  # type: ignore[call-overload]
    namespace = dict(vars(module))
    todo, seen = list(roots), set()
    while todo:
        name = todo.pop()
        func = vars(module)[name]
        if name in seen or not isinstance(func, types.FunctionType):
            continue
        seen.add(name)
        copy = types.FunctionType(func.__code__, namespace, name, func.__defaults__)
        namespace[name] = compile_helper(copy)
        todo += [
            n for n in func.__code__.co_names if isinstance(vars(module).get(n), types.FunctionType)
        ]
    return types.SimpleNamespace(**{name: namespace[name] for name in roots})


_AOT = _ahead_of_time()
#: Whether the steps run from the ahead-of-time build (else numba compiles them).
AHEAD_OF_TIME = _AOT is not None

Decorator = Callable[[Callable[..., Any]], Any]
if _AOT is None:
    from numba import njit

    _helper: Decorator = njit(cache=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)  # type: ignore[call-overload]
    _entry: Decorator = njit(cache=True)
    _kernels: Any = models if not models.AHEAD_OF_TIME else _numba_copies(models, _MODEL_KERNELS)
else:

    def _helper(func: Callable[..., Any]) -> Any:
        """Python source only: the ahead-of-time build holds the compiled steps."""
        return func

    _entry = _helper
    _kernels = models
_step, _rz, _eye, _copy, _mm = (getattr(_kernels, name) for name in _MODEL_KERNELS)
#: The models' digest as an integer, in the entry points' closure (numba's cache key).
_MODELS_STAMP = int(kernel_build.source_digest()[:12], 16)


@_helper
def _mmt(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a bᵀ (out aliases neither)."""
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            s = 0.0
            for k in range(a.shape[1]):
                s += a[i, k] * b[j, k]
            out[i, j] = s


@_helper
def _sym(p: np.ndarray, out: np.ndarray) -> None:
    """out = ½ (p + pᵀ) (out may be p)."""
    n = p.shape[0]
    for i in range(n):
        out[i, i] = p[i, i]
        for j in range(i + 1, n):
            v = 0.5 * (p[i, j] + p[j, i])
            out[i, j] = v
            out[j, i] = v


@_helper
def _rotation(phi: np.ndarray, out: np.ndarray) -> None:
    """out = exp([φ]×): kalman._rotation (Rodrigues, small-angle series below 1e-8 rad)."""
    x, y, z = phi[0], phi[1], phi[2]
    angle2 = x * x + y * y + z * z
    angle = math.sqrt(angle2)
    if angle < 1e-8:
        c_sin, c_cos = 1.0 - angle2 / 6, 0.5 - angle2 / 24
    else:
        c_sin, c_cos = math.sin(angle) / angle, (1.0 - math.cos(angle)) / angle2
    cxy, cxz, cyz = c_cos * x * y, c_cos * x * z, c_cos * y * z
    out[0, 0] = 1.0 - c_cos * (y * y + z * z)
    out[0, 1] = cxy - c_sin * z
    out[0, 2] = cxz + c_sin * y
    out[1, 0] = cxy + c_sin * z
    out[1, 1] = 1.0 - c_cos * (x * x + z * z)
    out[1, 2] = cyz - c_sin * x
    out[2, 0] = cxz - c_sin * y
    out[2, 1] = cyz + c_sin * x
    out[2, 2] = 1.0 - c_cos * (x * x + y * y)


@_helper
def _left_jacobian(phi: np.ndarray, phi_x: np.ndarray, phi_x2: np.ndarray, out: np.ndarray) -> None:
    """out = J_l(φ) of SO(3): kalman._left_jacobian; k, k2 work (3, 3)."""
    angle = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    phi_x[0, 0], phi_x[0, 1], phi_x[0, 2] = 0.0, -phi[2], phi[1]
    phi_x[1, 0], phi_x[1, 1], phi_x[1, 2] = phi[2], 0.0, -phi[0]
    phi_x[2, 0], phi_x[2, 1], phi_x[2, 2] = -phi[1], phi[0], 0.0
    _mm(phi_x, phi_x, phi_x2)
    if angle < 1e-6:
        for i in range(3):
            for j in range(3):
                out[i, j] = (1.0 if i == j else 0.0) + 0.5 * phi_x[i, j] + phi_x2[i, j] / 6.0
        return
    ca = (1.0 - np.cos(angle)) / angle**2
    cb = (angle - np.sin(angle)) / angle**3
    for i in range(3):
        for j in range(3):
            out[i, j] = (1.0 if i == j else 0.0) + ca * phi_x[i, j] + cb * phi_x2[i, j]


@_helper
def _inverse3(s: np.ndarray, out: np.ndarray) -> tuple[float, bool]:
    """(S⁻¹ into out, ln |det S|, ok) of S (3, 3) symmetrized, by its cofactors as
    kalman._innovation_inverse; ok False where det S is not a finite nonzero float."""
    s00, s11, s22 = s[0, 0], s[1, 1], s[2, 2]
    s01, s02, s12 = 0.5 * (s[0, 1] + s[1, 0]), 0.5 * (s[0, 2] + s[2, 0]), 0.5 * (s[1, 2] + s[2, 1])
    c00, c01, c02 = s11 * s22 - s12 * s12, s02 * s12 - s01 * s22, s01 * s12 - s02 * s11
    c11, c12, c22 = s00 * s22 - s02 * s02, s01 * s02 - s00 * s12, s00 * s11 - s01 * s01
    det = s00 * c00 + s01 * c01 + s02 * c02
    if det == 0.0 or not math.isfinite(det):
        return 0.0, False
    out[0, 0], out[0, 1], out[0, 2] = c00 / det, c01 / det, c02 / det
    out[1, 0], out[1, 1], out[1, 2] = c01 / det, c11 / det, c12 / det
    out[2, 0], out[2, 1], out[2, 2] = c02 / det, c12 / det, c22 / det
    return math.log(abs(det)), True


@_helper
def _quadratic(nu: np.ndarray, s_inv: np.ndarray) -> float:
    """(ν S⁻¹) ν, the NIS, in numpy's order."""
    out = 0.0
    for j in range(3):
        v = nu[0] * s_inv[0, j] + nu[1] * s_inv[1, j] + nu[2] * s_inv[2, j]
        out += v * nu[j]
    return out


@_helper
def _flow(
    ctl: tuple[Any, ...],
    envs: tuple[np.ndarray, ...],
    j0: int,
    dirn: int,
    h: float,
    count: int,
    g0: np.ndarray,
    w0: np.ndarray,
    prm: np.ndarray,
    rzs: np.ndarray,
    wk3: tuple[np.ndarray, ...],
    wk4: tuple[np.ndarray, ...],
    mats: np.ndarray,
    gs: np.ndarray,
    ws: np.ndarray,
) -> int:
    """``count`` RKMK4 steps of length h from node j0 with the Jacobian, as models._integrate
    for one block: returns the index c with the result in gs[c], ws[c]; Φ in mats[1]."""
    kv, v3, m33, s3, s33 = wk3
    dk, fp = wk4
    _copy(g0, gs[0])
    for ax in range(3):
        ws[0, ax] = w0[ax]
    _eye(mats[1])
    cur = 0
    j = j0
    jac = count >= 0
    for _ in range(count):
        _step(
            ctl, envs, j, dirn, h, gs[cur], ws[cur], prm, jac, gs[1 - cur], ws[1 - cur],
            mats[0], rzs, kv, dk, v3, m33, fp, s3, s33,
        )  # fmt: skip
        cur = 1 - cur
        _mm(mats[0], mats[1], mats[2])
        _copy(mats[2], mats[1])
        j += 2 * dirn
    return cur


@_helper
def _block_sandwich(
    phi: np.ndarray, p: np.ndarray, out: np.ndarray, tmp: np.ndarray, phit: np.ndarray
) -> None:
    """out = A p Aᵀ with A = diag(Φ, I) (Φ (m, m), p (n, n)); tmp (n, n), phit (m, m) work.
    Each sum runs over k in ascending order, the inner loops along rows (vectorized)."""
    m, n = phi.shape[0], p.shape[0]
    for i in range(n):  # tmp = A p
        if i < m:
            for j in range(n):
                tmp[i, j] = 0.0
            for k in range(m):
                f = phi[i, k]
                for j in range(n):
                    tmp[i, j] += f * p[k, j]
        else:
            for j in range(n):
                tmp[i, j] = p[i, j]
    for i in range(m):
        for j in range(m):
            phit[i, j] = phi[j, i]
    for i in range(n):  # out = tmp Aᵀ
        for j in range(m):
            out[i, j] = 0.0
        for k in range(m):
            f = tmp[i, k]
            for j in range(m):
                out[i, j] += f * phit[k, j]
        for j in range(m, n):
            out[i, j] = tmp[i, j]


@_helper
def _reset(p: np.ndarray, dtheta: np.ndarray, tmp: np.ndarray) -> None:
    """p ← sym(R p Rᵀ), R = I with I − ½[δθ]× on the attitude block (kalman._reset)."""
    n = p.shape[0]
    t = np.empty((3, 3))
    t[0, 0], t[0, 1], t[0, 2] = 1.0, 0.5 * dtheta[2], -0.5 * dtheta[1]
    t[1, 0], t[1, 1], t[1, 2] = -0.5 * dtheta[2], 1.0, 0.5 * dtheta[0]
    t[2, 0], t[2, 1], t[2, 2] = 0.5 * dtheta[1], -0.5 * dtheta[0], 1.0
    for i in range(n):  # tmp = R p
        for j in range(n):
            if i < 3:
                tmp[i, j] = t[i, 0] * p[0, j] + t[i, 1] * p[1, j] + t[i, 2] * p[2, j]
            else:
                tmp[i, j] = p[i, j]
    for i in range(n):  # p = tmp Rᵀ
        for j in range(n):
            if j < 3:
                p[i, j] = tmp[i, 0] * t[j, 0] + tmp[i, 1] * t[j, 1] + tmp[i, 2] * t[j, 2]
            else:
                p[i, j] = tmp[i, j]
    _sym(p, p)


@_helper
def _update(
    p: np.ndarray,
    g: np.ndarray,
    x: np.ndarray,
    b: np.ndarray,
    pbt: np.ndarray,
    s_inv: np.ndarray,
    nu: np.ndarray,
    rm: np.ndarray,
    wk: tuple[np.ndarray, ...],
    x_at: int,
) -> None:
    """The Joseph update and reset of kalman._update, in place on p (n, n), g, x (n − x_at:
    the tangent state from ``x_at`` on, after δθ)."""
    gain, ikh, t1, t2, dx, rot, g1, ikht = wk
    n = p.shape[0]
    for i in range(n):
        for j in range(3):
            gain[i, j] = pbt[i, 0] * s_inv[0, j] + pbt[i, 1] * s_inv[1, j] + pbt[i, 2] * s_inv[2, j]
    for i in range(n):
        for j in range(n):
            ikh[i, j] = (1.0 if i == j else 0.0) - (
                gain[i, 0] * b[0, j] + gain[i, 1] * b[1, j] + gain[i, 2] * b[2, j]
            )
        dx[i] = gain[i, 0] * nu[0] + gain[i, 1] * nu[1] + gain[i, 2] * nu[2]
    for i in range(n):
        for j in range(n):
            ikht[i, j] = ikh[j, i]
    _mm(ikh, p, t1)
    _mm(t1, ikht, t2)
    gr = np.empty((n, 3))
    for i in range(n):
        for j in range(3):
            gr[i, j] = gain[i, 0] * rm[0, j] + gain[i, 1] * rm[1, j] + gain[i, 2] * rm[2, j]
    for i in range(n):
        for j in range(n):
            p[i, j] = t2[i, j] + (
                gr[i, 0] * gain[j, 0] + gr[i, 1] * gain[j, 1] + gr[i, 2] * gain[j, 2]
            )
    _reset(p, dx, t1)
    _rotation(dx, rot)
    _mm(g, rot, g1)
    _copy(g1, g)
    for i in range(n - x_at):
        x[i] += dx[x_at + i]


@_helper
def _gate(nis: float, run: int, gate: float, max_run: int) -> tuple[bool, int]:
    """(reject, consecutive rejections after this one) of kalman._gate."""
    if nis > gate and run < max_run:
        return True, run + 1
    return False, 0


def _make_ekf(stamp: int) -> Any:
    @_entry
    def _ekf_steps(
        ctl: tuple[Any, ...],
        envs: tuple[np.ndarray, ...],
        nodes: np.ndarray,
        h2: float,
        field: np.ndarray,
        meas: np.ndarray,
        has_h: np.ndarray,
        w_meas: np.ndarray,
        w_var: np.ndarray,
        has_w: np.ndarray,
        g0: np.ndarray,
        x0: np.ndarray,
        p0: np.ndarray,
        lq: np.ndarray,
        rm: np.ndarray,
        x_at: int,
        omega_at: int,
        params_at: int,
        npar: int,
        bias_at: int,
        gyro_bias_at: int,
        mounting_at: int,
        gate: float,
        max_run: int,
        n_from: int,
        runs: np.ndarray,
        out_g: np.ndarray,
        out_x: np.ndarray,
        out_p: np.ndarray,
        out_pp: np.ndarray,
        nis: np.ndarray,
        logdet: np.ndarray,
        rejected: np.ndarray,
        innov: np.ndarray,
        gyro_nis: np.ndarray,
        gyro_rejected: np.ndarray,
    ) -> int:
        """The steps n_from.. of kalman.ekf from the state (g0, x0, p0) before step n_from and
        the consecutive rejections ``runs``; returns the step where the Python loop must take
        over (len(nodes) when all ran), ``runs`` updated. The ``*_at`` are the blocks' first
        indices in x (kalman._kernel_layout; −1: not in the state), x the tangent state from
        ``x_at`` on (δθ before it)."""
        if stamp < 0:  # never: puts the models' digest into numba's cache key
            return -1
        k_n = nodes.shape[0]
        n = p0.shape[0]
        m = x_at + params_at + npar  # (δθ, ω, params): Φ's block
        mounted = mounting_at >= 0
        g, x, p = g0.copy(), x0.copy(), p0.copy()
        prm = np.empty(npar)
        rzs = np.empty((2, 3, 3))
        _rz(0.5 * h2, rzs[0])
        _rz(h2, rzs[1])
        wk3 = (
            np.empty((2, 4, 3)),
            np.empty((models.STEP_VECTORS, 3)),
            np.empty((models.STEP_MATRICES, 3, 3)),
            np.empty((models.RHS_VECTORS, 3)),
            np.empty((models.RHS_MATRICES, 3, 3)),
        )
        wk4 = (np.empty((2, 4, 3, m)), np.empty((3, npar)))
        mats = np.empty((3, m, m))
        gs, ws = np.empty((2, 3, 3)), np.empty((2, 3))
        tmp = np.empty((n, n))
        b, bw = np.zeros((3, n)), np.zeros((3, n))
        for ax in range(3):
            b[ax, x_at + bias_at + ax] = 1.0
            if gyro_bias_at >= 0:
                bw[ax, x_at + omega_at + ax] = 1.0
                bw[ax, x_at + gyro_bias_at + ax] = 1.0
        pbt, s, s_inv, r_w = np.empty((n, 3)), np.empty((3, 3)), np.empty((3, 3)), np.zeros((3, 3))
        hb, ht, nu = np.empty(3), np.empty(3), np.empty(3)
        rot_mu, bth, jl, k1, k2 = (
            np.empty((3, 3)),
            np.empty((3, 3)),
            np.empty((3, 3)),
            np.empty((3, 3)),
            np.empty((3, 3)),
        )
        wk = (
            np.empty((n, 3)),
            np.empty((n, n)),
            np.empty((n, n)),
            np.empty((n, n)),
            np.empty(n),
            np.empty((3, 3)),
            np.empty((3, 3)),
            np.empty((n, n)),
        )
        phit = np.empty((m, m))
        run, run_w = runs[0], runs[1]
        for step in range(n_from, k_n):
            runs[0], runs[1] = run, run_w  # the counts before this step, should it stop here
            if step > 0:
                for ip in range(npar):
                    prm[ip] = x[params_at + ip]
                count = (nodes[step] - nodes[step - 1]) // 2
                c = _flow(
                    ctl,
                    envs,
                    nodes[step - 1],
                    1,
                    h2,
                    count,
                    g,
                    x[omega_at : omega_at + 3],
                    prm,
                    rzs,
                    wk3,
                    wk4,
                    mats,
                    gs,
                    ws,
                )
                _copy(gs[c], g)
                for ax in range(3):
                    x[omega_at + ax] = ws[c, ax]
                _block_sandwich(mats[1], p, out_pp[step], tmp, phit)
                for i in range(n):
                    for j in range(n):
                        out_pp[step, i, j] += lq[i, j]
                _sym(out_pp[step], p)
            _copy(p, out_pp[step])
            if has_h[step]:
                for i in range(3):
                    hb[i] = (
                        g[0, i] * field[step, 0]
                        + g[1, i] * field[step, 1]
                        + g[2, i] * field[step, 2]
                    )
                if mounted:
                    _rotation(x[mounting_at : mounting_at + 3], rot_mu)
                    for i in range(3):
                        ht[i] = rot_mu[0, i] * hb[0] + rot_mu[1, i] * hb[1] + rot_mu[2, i] * hb[2]
                    k1[0, 0], k1[0, 1], k1[0, 2] = 0.0, -ht[2], ht[1]
                    k1[1, 0], k1[1, 1], k1[1, 2] = ht[2], 0.0, -ht[0]
                    k1[2, 0], k1[2, 1], k1[2, 2] = -ht[1], ht[0], 0.0
                    _mmt(k1, rot_mu, bth)
                    _left_jacobian(x[mounting_at : mounting_at + 3], k1, k2, jl)
                    for i in range(3):
                        for j in range(3):
                            b[i, j] = bth[i, j]
                            b[i, x_at + mounting_at + j] = (
                                bth[i, 0] * jl[0, j] + bth[i, 1] * jl[1, j] + bth[i, 2] * jl[2, j]
                            )
                else:
                    for i in range(3):
                        ht[i] = hb[i]
                    b[0, 0], b[0, 1], b[0, 2] = 0.0, -ht[2], ht[1]
                    b[1, 0], b[1, 1], b[1, 2] = ht[2], 0.0, -ht[0]
                    b[2, 0], b[2, 1], b[2, 2] = -ht[1], ht[0], 0.0
                for i in range(3):
                    nu[i] = meas[step, i] - ht[i] - x[bias_at + i]
                _mmt(p, b, pbt)
                _mm(b, pbt, s)
                for i in range(3):
                    for j in range(3):
                        s[i, j] += rm[i, j]
                ld, ok = _inverse3(s, s_inv)
                if not ok:
                    return step
                logdet[step] = ld
                for i in range(3):
                    innov[step, i] = nu[i]
                nis[step] = _quadratic(nu, s_inv)
                rejected[step], run = _gate(nis[step], run, gate, max_run)
                if not rejected[step]:
                    _update(p, g, x, b, pbt, s_inv, nu, rm, wk, x_at)
            if has_w[step]:
                for i in range(3):
                    nu[i] = w_meas[step, i] - x[omega_at + i] - x[gyro_bias_at + i]
                    r_w[i, i] = w_var[step, i]
                for i in range(n):
                    for j in range(3):
                        pbt[i, j] = p[i, x_at + omega_at + j] + p[i, x_at + gyro_bias_at + j]
                _mm(bw, pbt, s)
                for i in range(3):
                    for j in range(3):
                        s[i, j] += r_w[i, j]
                ld, ok = _inverse3(s, s_inv)
                if not ok:
                    return step
                gyro_nis[step] = _quadratic(nu, s_inv)
                gyro_rejected[step], run_w = _gate(gyro_nis[step], run_w, gate, max_run)
                if not gyro_rejected[step]:
                    _update(p, g, x, bw, pbt, s_inv, nu, r_w, wk, x_at)
            _copy(g, out_g[step])
            for i in range(n - x_at):
                out_x[step, i] = x[i]
            _copy(p, out_p[step])
        runs[0], runs[1] = run, run_w
        return k_n

    return _ekf_steps


@_helper
def _solve_spd(
    mm: np.ndarray, rhs: np.ndarray, out: np.ndarray, lu: np.ndarray, piv: np.ndarray
) -> bool:
    """out = M⁻¹ B, Jacobi-scaled, as kalman._solve_spd (LU with partial pivoting in place of
    LAPACK's); False where a scale or a pivot is not a finite nonzero float."""
    n = mm.shape[0]
    sc = np.empty(n)
    for i in range(n):
        sc[i] = 1.0 / np.sqrt(mm[i, i])
        if not math.isfinite(sc[i]):
            return False
    for i in range(n):
        for j in range(n):
            lu[i, j] = mm[i, j] * (sc[i] * sc[j])
    _sym(lu, lu)
    for i in range(n):
        for j in range(rhs.shape[1]):
            out[i, j] = sc[i] * rhs[i, j]
    for k in range(n):  # LU with partial pivoting (LAPACK dgetf2), applied to out
        best, piv_k = abs(lu[k, k]), k
        for i in range(k + 1, n):
            if abs(lu[i, k]) > best:
                best, piv_k = abs(lu[i, k]), i
        if not (best > 0.0 and math.isfinite(best)):
            return False
        piv[k] = piv_k
        if piv_k != k:
            for j in range(n):
                lu[k, j], lu[piv_k, j] = lu[piv_k, j], lu[k, j]
        inv = 1.0 / lu[k, k]
        for i in range(k + 1, n):
            lu[i, k] *= inv
            f = lu[i, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    lu[i, j] -= f * lu[k, j]
    for k in range(n):  # the row swaps on B, then L y = B, U z = y
        if piv[k] != k:
            for j in range(out.shape[1]):
                out[k, j], out[piv[k], j] = out[piv[k], j], out[k, j]
    nr = out.shape[1]
    for i in range(n):  # L y = B, row by row (each sum over k ascending)
        for k in range(i):
            f = lu[i, k]
            for j in range(nr):
                out[i, j] -= f * out[k, j]
    for i in range(n - 1, -1, -1):  # U z = y
        for k in range(i + 1, n):
            f = lu[i, k]
            for j in range(nr):
                out[i, j] -= f * out[k, j]
        for j in range(nr):
            out[i, j] /= lu[i, i]
    for i in range(n):
        for j in range(out.shape[1]):
            out[i, j] *= sc[i]
    return True


def _make_smooth(stamp: int) -> Any:
    @_entry
    def _smooth_steps(
        ctl: tuple[Any, ...],
        envs: tuple[np.ndarray, ...],
        nodes: np.ndarray,
        h2: float,
        f_g: np.ndarray,
        f_x: np.ndarray,
        f_p: np.ndarray,
        f_pp: np.ndarray,
        lq: np.ndarray,
        x_at: int,
        omega_at: int,
        params_at: int,
        npar: int,
        literal: bool,
        max_corr: float,
        max_ratio: float,
        n_from: int,
        out_g: np.ndarray,
        out_x: np.ndarray,
        out_q: np.ndarray,
        stopped: np.ndarray,
    ) -> int:
        """The nodes n_from, n_from − 1, .. 0 of kalman.smooth; returns the node where the
        Python loop must take over (−1 when all ran), stopped[0] the node where the backward
        pass diverged (−1 if it did not). ``x_at``, ``omega_at``, ``params_at``, ``npar``: as
        in the filter's steps."""
        if stamp < 0:  # never: puts the models' digest into numba's cache key
            return -1
        n = f_p.shape[1]
        m = x_at + params_at + npar  # (δθ, ω, params): Φ's block
        prm = np.empty(npar)
        rzs = np.empty((2, 3, 3))
        _rz(-0.5 * h2, rzs[0])
        _rz(-h2, rzs[1])
        wk3 = (
            np.empty((2, 4, 3)),
            np.empty((models.STEP_VECTORS, 3)),
            np.empty((models.STEP_MATRICES, 3, 3)),
            np.empty((models.RHS_VECTORS, 3)),
            np.empty((models.RHS_MATRICES, 3, 3)),
        )
        wk4 = (np.empty((2, 4, 3, m)), np.empty((3, npar)))
        mats = np.empty((3, m, m))
        gs, ws = np.empty((2, 3, 3)), np.empty((2, 3))
        mm, dt_, d, lu = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
        tmp, q, jm = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
        jmt, i_d, i_dt, phit = (
            np.empty((n, n)),
            np.empty((n, n)),
            np.empty((n, n)),
            np.empty((m, m)),
        )
        q_next, jqj = np.empty((n, n)), np.empty((n, n))
        piv = np.empty(n, dtype=np.int64)
        e, rot, g1 = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
        delta, corr = np.empty(n), np.empty(n)
        stopped[0] = -1
        for node in range(n_from, -1, -1):
            for ip in range(npar):
                prm[ip] = out_x[node + 1, params_at + ip]
            count = (nodes[node + 1] - nodes[node]) // 2
            c = _flow(
                ctl,
                envs,
                nodes[node + 1],
                -1,
                -h2,
                count,
                out_g[node + 1],
                out_x[node + 1, omega_at : omega_at + 3],
                prm,
                rzs,
                wk3,
                wk4,
                mats,
                gs,
                ws,
            )
            p_n = f_p[node]
            if literal:
                _block_sandwich(mats[1], f_pp[node + 1], mm, tmp, phit)
            else:
                _block_sandwich(mats[1], lq, mm, tmp, phit)
                for i in range(n):
                    for j in range(n):
                        mm[i, j] = p_n[i, j] + mm[i, j]
            if not _solve_spd(mm, p_n, dt_, lu, piv):
                return node
            for i in range(n):
                for j in range(n):
                    d[i, j] = dt_[j, i]
            for i in range(3):  # F⁻¹(x̃_{n+1}) ⊖ x̂_n: log(ĝ_nᵀ g_back)
                for j in range(3):
                    e[i, j] = (
                        f_g[node, 0, i] * gs[c, 0, j]
                        + f_g[node, 1, i] * gs[c, 1, j]
                        + f_g[node, 2, i] * gs[c, 2, j]
                    )
            cos_angle = min(max((e[0, 0] + e[1, 1] + e[2, 2] - 1.0) * 0.5, -1.0), 1.0)
            angle = math.acos(cos_angle)
            if angle >= math.pi - 0.01:
                return node
            if angle < 1e-6:
                scale = 0.5 + angle**2 / 12
            else:
                scale = angle / (2 * math.sqrt(1.0 - cos_angle * cos_angle))
            delta[0] = (e[2, 1] - e[1, 2]) * scale
            delta[1] = (e[0, 2] - e[2, 0]) * scale
            delta[2] = (e[1, 0] - e[0, 1]) * scale
            for ax in range(3):
                delta[x_at + omega_at + ax] = ws[c, ax] - f_x[node, omega_at + ax]
            for i in range(params_at, n - x_at):  # the constants: params, Δ[, b_g][, μ]
                delta[x_at + i] = out_x[node + 1, i] - out_x[node, i]
            finite = True
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += d[i, j] * delta[j]
                corr[i] = acc
                finite = finite and math.isfinite(acc)
            norm = math.sqrt(corr[0] ** 2 + corr[1] ** 2 + corr[2] ** 2)
            if not (finite and norm <= max_corr):
                stopped[0] = node
                return -1
            for i in range(n):  # J = D A⁻¹, A⁻¹ = diag(Φ, I); Jᵀ
                for j in range(m):
                    jm[i, j] = 0.0
                for k in range(m):
                    f = d[i, k]
                    for j in range(m):
                        jm[i, j] += f * mats[1, k, j]
                for j in range(m, n):
                    jm[i, j] = d[i, j]
            for i in range(n):
                for j in range(n):
                    jmt[i, j] = jm[j, i]
            for i in range(n):  # I − D and its transpose I − Dᵀ, then (I − D) P (I − D)ᵀ
                for j in range(n):
                    i_d[i, j] = (1.0 if i == j else 0.0) - d[i, j]
                    i_dt[i, j] = (1.0 if i == j else 0.0) - dt_[i, j]
            _mm(i_d, p_n, tmp)
            _mm(tmp, i_dt, q)
            for i in range(n):  # + J (Q_{n+1} + L) Jᵀ
                for j in range(n):
                    q_next[i, j] = out_q[node + 1, i, j] + lq[i, j]
            _mm(jm, q_next, tmp)
            _mm(tmp, jmt, jqj)
            for i in range(n):
                for j in range(n):
                    q[i, j] += jqj[i, j]
            _reset(q, corr, tmp)
            if not (q[0, 0] + q[1, 1] + q[2, 2]) <= max_ratio * (p_n[0, 0] + p_n[1, 1] + p_n[2, 2]):
                stopped[0] = node
                return -1
            _rotation(corr, rot)
            _mm(f_g[node], rot, g1)
            _copy(g1, out_g[node])
            for i in range(n - x_at):
                out_x[node, i] += corr[x_at + i]
            _copy(q, out_q[node])
        return -1

    return _smooth_steps


#: The compiled entry points (numba's dispatchers, or the ahead-of-time build's functions).
ENTRY_KERNELS: tuple[Any, ...] = (
    (_make_ekf(_MODELS_STAMP), _make_smooth(_MODELS_STAMP))
    if _AOT is None
    else (_AOT._ekf_steps, _AOT._smooth_steps)
)
ekf_steps, smooth_steps = ENTRY_KERNELS
