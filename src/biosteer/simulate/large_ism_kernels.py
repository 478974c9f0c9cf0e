"""Numba kernel of the large-flock inertial spin model (see ``biosteer.simulate.large_ism``).

Imported lazily. Arrays are in the engine's slot order. The kernel repeats, per agent, the
formulas of ``biosteer.laws.ism`` (the neighbour force, the noise impulse, the exact
zero-order-hold spin step, the curvature and the contrast) in the same order of operations,
so results agree with the exact engine to round-off.
"""

from __future__ import annotations

import math

import numpy as np

from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)

from biosteer.simulate.large_frame_kernels import normals, tangent  # noqa: E402
from biosteer.simulate.large_kernels import scatter_state_row  # noqa: E402
from biosteer.simulate.large_sums import split  # noqa: E402


@nb.njit(cache=True, parallel=True, error_model="numpy")
def ism_controls(frame, speed, chosen, spin, kicks, kick, coupling, decay, phi, psi, dt,
                 inertia, turning, sigma, curvature, held, theta, grids, nchunk):
    """The ISM's spin step and curvature for every slot, given its K nearest.

    Parameters
    ----------
    frame : (n, 1, 2) or (n, 1, 4) float and speed : (n,) or (1,) float, m/s, as
        ``LargeTVA`` keeps them (see ``biosteer.simulate.large_kernels.tva_controls``).
    chosen : (n, K) int, slots of the K nearest of each slot, nearest first.
    spin : (n, d - 1) float, the spin w (chi rad/s), advanced in place over the step.
    kicks : (n, d - 1) standard normals in slot order, or (0, d - 1): the noise impulse is
        ``kick * kicks[i]``; kick : float, ``sqrt(2 eta T dt)``.
    coupling : float, J (1/s^2); decay : ``exp(-gamma dt)``; phi, psi : ``phi(gamma dt)``,
        ``psi(gamma dt)`` of ``biosteer.laws.ism``; dt : float, s; inertia : chi.
    turning : (n, d - 1) standard normals of the turning noise in slot order, or
        (0, d - 1); sigma : float, rad/s (added as ``with_turning_noise`` adds it).
    curvature : (n, d - 1) float, 1/m, written; held : (n, d - 1), written: the spin the step
        started from (after the impulse), the ``spin`` diagnostic; theta : (n,), written: the
        contrast ``1 - x_i . x_N``.
    grids : (4,) float, ``large_sums.exact_sums``: the contrast's sums exact.
    nchunk : int, work units.

    Returns
    -------
    (nchunk, 2) float, the contrast summed over each chunk, on ``exact_sums``' two grids
    (their sum is the flock's, the same bits in any order).
    """
    n, d = frame.shape[0], curvature.shape[1] + 1
    sp = 1 if speed.shape[0] == n else 0
    k = chosen.shape[1]
    noisy = kicks.shape[0] == n
    turned = turning.shape[0] == n
    nchunk = max(min(n, nchunk), 1)
    per = (n + nchunk - 1) // nchunk
    sums = np.zeros((nchunk, 2))
    for ch in nb.prange(nchunk):
        acc = left = 0.0
        for i in range(ch * per, min(n, (ch + 1) * per)):
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for t in range(k):
                j = chosen[i, t]
                if d == 3:
                    f0, f1, f2 = tangent(frame, j)
                    s0 += f0
                    s1 += f1
                    s2 += f2
                else:
                    s0 += frame[j, 0, 0]
                    s1 += frame[j, 0, 1]
            nu_i = speed[i * sp]
            if d == 3:
                t0, t1, t2 = tangent(frame, i)
                y0, y1, y2, z0, z1, z2 = normals(frame, i)
            else:
                t0, t1, t2 = frame[i, 0, 0], frame[i, 0, 1], 0.0
                y0 = y1 = y2 = z0 = z1 = z2 = 0.0
            for b in range(d - 1):
                if d == 3:
                    proj = (y0 * s0 + y1 * s1 + y2 * s2 if b == 0
                            else z0 * s0 + z1 * s1 + z2 * s2)
                else:
                    proj = -t1 * s0 + t0 * s1
                force = coupling * proj
                w = spin[i, b]
                if noisy:
                    w = w + kick * kicks[i, b]
                held[i, b] = w
                spin[i, b] = w * decay + force * dt * phi
                mean = w * phi + force * dt * psi
                c = mean / (inertia * nu_i)
                if turned:
                    c = c + (sigma * turning[i, b]) / nu_i
                curvature[i, b] = c
            norm = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
            scale = norm if norm > 0 else 1.0
            dot = t0 * (s0 / scale) + t1 * (s1 / scale)
            if d == 3:
                dot += t2 * (s2 / scale)
            theta[i] = 1.0 - dot
            on, rest = split(theta[i], grids[0], grids[1])  # exact: see ``exact_sums``
            acc += on
            left += rest
        sums[ch, 0] = acc
        sums[ch, 1] = left
    return sums


@nb.njit(cache=True, parallel=True, error_model="numpy")
def scatter_ism(ids, position, frame, speed, curvature, chosen, held, theta, out_position,
                out_frame, out_speed, out_curvature, out_neighbours, out_spin, out_theta):
    """The state and the ISM's diagnostics of every slot written at its agent index
    ``ids[s]`` in one pass: ``out_neighbours`` (n, K) int64 gets the agent indices of
    ``chosen`` (slots); the other ``out_*`` arrays have the shapes of their inputs."""
    n, d = position.shape
    k = chosen.shape[1]
    for s in nb.prange(n):
        a = ids[s]
        scatter_state_row(s, a, position, frame, speed, curvature, out_position, out_frame,
                          out_speed, out_curvature)
        for b in range(d - 1):
            out_spin[a, b] = held[s, b]
        out_theta[a] = theta[s]
        for t in range(k):
            out_neighbours[a, t] = ids[chosen[s, t]]
