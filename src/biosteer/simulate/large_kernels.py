"""Numba kernels of the large-flock TVA engine: candidate lists, neighbours + TVA law.

Imported lazily by ``biosteer.simulate.large``. All arrays are in the engine's slot order
(cell order); ``ids`` maps a slot to its agent index, which breaks distance ties. The law
repeats, per agent, the formulas of ``biosteer.laws.tva`` (on sums rather than means, see
``tva_controls``), so results agree with the array engine to round-off; the exact step is
``biosteer.simulate.large_step_kernels``'s.
"""

from __future__ import annotations

import math

import numpy as np

from biosteer.neighbours.ball_kernels import knn_ball_rows
from biosteer.neighbours.grid_kernels import before, dist2, knn_range
from biosteer.neighbours.numba_cache import configure_cache
from biosteer.simulate.large_frame_kernels import (
    normals,
    tangent,
    write_frame,
)
from biosteer.simulate.large_list_kernels import DOWN32, decode, spill_row, store_row
from biosteer.simulate.large_noise import keyed_normal
from biosteer.simulate.large_sums import LANES, REST, add_lanes

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)

#: columns of the per-chunk sums of ``tva_controls``: contrast, failed lists, fallbacks,
#: tangents (3), velocities (3), (a maximum, not a sum) the farthest stray, then what the
#: contrast and the tangents left on their first grid (see ``exact_sums``)
N_SUMS = 14
STRAYED = 9


@nb.njit(cache=True, parallel=True, error_model="numpy")
def build_lists(position, ids, cell_start, cell_items, cell_key, table, origin, dims, inv_h,
                margin, warm, lists, spill, spilled, rel, span, tier, bound, stamp, nchunk):
    """Candidate lists: the ``m`` nearest of every slot (``lists`` (n, m), written, sorted;
    offsets or slots, see ``large_list_kernels``) and ``bound`` (n, 2) (float32 or
    float64), the distances of the ``tier``-th and of the m-th, rounded down (``inf`` when
    the list holds everyone): every agent outside the first ``tier`` entries is at least
    ``bound[i, 0]`` away, every agent outside the list at least ``bound[i, 1]``. ``warm``:
    start from the rows held (with their ``spill``, ``spilled``); a cold row starts from
    the row before it. ``stamp`` (n,) int scratch, filled with -1 on entry, or empty.

    With a stamp, on a dense grid of consecutive cells (after the re-sort), every row is
    searched by ``ball_kernels.knn_ball``; otherwise by ``grid_kernels.knn_range`` (which
    uses the stamp too). The lists are the same.

    Returns the number of rows marked for spilling (an offset beyond ``span``); their
    lists are for ``large_list_kernels.spill_lists`` to store.
    """
    n = position.shape[0]
    m = lists.shape[1]
    everyone = m >= n - 1
    # cells of consecutive slots on a dense grid, and marks: the ball search
    ball = cell_items.shape[0] == 0 and table.shape[0] == 0 and stamp.shape[0] == n
    nchunk = max(min(n, nchunk), 1)
    per = (n + nchunk - 1) // nchunk
    marked = np.zeros(nchunk, dtype=np.int64)
    for ch in nb.prange(nchunk):
        i0 = ch * per
        i1 = min(n, i0 + per)
        # the chunk's slots, then stored as offsets (a row is read before it is written)
        found = np.empty((max(i1 - i0, 0), m), dtype=np.int64)
        for i in range(i0, i1):
            if warm:
                decode(lists, spill, spilled, rel, i, found, i - i0)
            else:
                found[i - i0, 0] = -1  # searched cold
        if not ball:
            knn_range(i0, i1, m, found, position, ids, cell_start, cell_items, cell_key, table,
                      origin, dims, inv_h, margin, np.zeros(3), 0.0, found, np.empty((0, m)),
                      i0, stamp)
        else:
            knn_ball_rows(i0, i1, found, position, ids, cell_start, cell_items, cell_key,
                          table, origin, dims, inv_h, margin, stamp)
        for i in range(i0, i1):
            if not store_row(position, found, i - i0, i, lists, rel, span, tier, bound,
                              everyone):
                marked[ch] += 1
    return marked.sum()


@nb.njit(cache=True, error_model="numpy", inline="always")
def _distances(rows, r, base, lo, hi, x0, x1, x2, position, d2s, sl):
    """Squared distances from (x0, x1[, x2]) to the slots ``rows[r, lo:hi] + base`` into
    ``d2s``, the slots into ``sl``; returns whether they are strictly increasing (after
    ``d2s[lo - 1]``), checked on the way, in registers and without branches. Inlined (numba
    IR): one copy reads int16 offsets, one int32 slots, neither decodes the row first (a
    pass of its own cost 5-8 ns per agent-step in 2D)."""
    prev = d2s[lo - 1] if lo > 0 else -1.0
    ordered = True
    for t in range(lo, hi):
        j = rows[r, t] + base
        d2 = dist2(position, j, x0, x1, x2)
        d2s[t] = d2
        sl[t] = j
        ordered &= (d2 > prev) & (d2 - prev > 1e-15 * d2)
        prev = d2
    return ordered


@nb.njit(cache=True, error_model="numpy", inline="always")
def _row_distances(lists, spill, q, i, base, lo, hi, x0, x1, x2, position, d2s, sl):
    """``_distances`` of row ``i``, wherever it is kept (``q``: see ``spill_row``)."""
    if q < 0:
        return _distances(lists, i, base, lo, hi, x0, x1, x2, position, d2s, sl)
    return _distances(spill, q, 0, lo, hi, x0, x1, x2, position, d2s, sl)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _proves(d2, limit, own, dmax, slop):
    """Whether ``sqrt(d2)`` is nearer than anyone beyond ``limit`` (see ``tva_controls``)."""
    return limit == math.inf or math.sqrt(d2) * (1.0 + 1e-12) + slop < limit - own - dmax


@nb.njit(cache=True, error_model="numpy", inline="always")
def _rank(d2s, sl, ids, lo, hi):
    """Insertion sort of ``d2s[lo:hi]`` (and ``sl``) into the sorted ``d2s[:lo]`` by (distance,
    id): whether anything moved. Ids are only looked up for near ties."""
    moved = False
    for t in range(lo, hi):
        kd = d2s[t]
        ks = sl[t]
        u = t
        while u > 0:
            e = d2s[u - 1]
            if kd > e and kd - e > 1e-15 * kd:
                break
            if not (kd < e and e - kd > 1e-15 * e) and not before(
                    kd, ids[ks], e, ids[sl[u - 1]]):
                break
            d2s[u] = e
            sl[u] = sl[u - 1]
            u -= 1
        if u != t:
            d2s[u] = kd
            sl[u] = ks
            moved = True
    return moved


@nb.njit(cache=True, error_model="numpy", inline="always")
def _keep_ranked(lists, spill, q, i, base, hi, sl):
    """The slots ``sl[:hi]`` written back as row ``i``'s first ``hi`` entries, wherever it
    is kept (``q``: see ``spill_row``)."""
    for t in range(hi):
        if q < 0:
            lists[i, t] = sl[t] - base
        else:
            spill[q, t] = sl[t]


@nb.njit(cache=True, error_model="numpy")
def _rank_tier(lists, spill, q, i, base, tier, x0, x1, x2, position, d2s, sl, ids):
    """Row ``i``'s first ``tier`` entries ranked by (distance, id) into ``d2s`` and ``sl``,
    and kept in that order (rare: a held row that falls back, see ``tva_controls``)."""
    ordered = _row_distances(lists, spill, q, i, base, 0, tier, x0, x1, x2, position, d2s, sl)
    if not ordered and _rank(d2s, sl, ids, 1, tier):
        _keep_ranked(lists, spill, q, i, base, tier, sl)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def tva_controls(position, frame, speed, ids, lists, spill, spilled, rel, tier, bound, ref,
                 centre, shift, dmax, slop, grid_shift, grid_slop,
                 expire, travel, k, mu, tol,
                 cell_start, cell_items, cell_key, table, origin, dims, inv_h, margin, curvature,
                 keep, rows, chosen,
                 theta, fallback, defined, extra, noise_key, sigma, big, grids, nchunk):
    """Exact neighbours from the candidate lists, and the TVA law (Algorithm 1), every slot.

    Parameters
    ----------
    position : (n, d) float, m; frame : (n, 1, 2) float, the tangent (the normal is
        (-x1, x0)), or (n, 1, 4) in 3D, the frame's quaternion (see
        ``large_frame_kernels``); speed : (n,) or (1,) (one speed for all), m/s.
    ids : (n,) int, agent indices (break distance ties).
    lists : (n, m) int, with spill (s, m), spilled (s,) and rel: the candidates (see
        ``large_list_kernels``); the first ``tier`` (>= K + 1) entries are re-sorted in place
        by (distance, id) when ranked, the others only looked at when those do not suffice.
    bound : (n, 2) float, m: every agent outside the first ``tier`` entries (outside the
        list) was at least ``bound[i, 0]`` (``bound[i, 1]``) from ``i`` at the positions
        ``centre + ref`` (``ref`` (n, d), centre (3,)) the lists were built on (see
        ``build_lists``).
    shift : (3,) float, m, and dmax : float, m: ``|position_j - centre - ref_j - shift| <=
        dmax`` for all j (a bound: the last step's farthest stray, measured here, plus how
        far a step moves an agent), so an outsider is now farther than ``bound_i - delta_i -
        dmax``. slop : float, m, absolute rounding allowance.
    grid_shift : (3,) float, m, and grid_slop : float, m: ``|position_j - g_j - grid_shift|
        <= dmax + slop + grid_slop`` for the positions ``g`` the grid below indexes (those of
        the last rebuild; ``shift`` and 0 until a refresh moves ``ref`` on, see
        ``biosteer.simulate.large_refresh``).
    expire : (n,) float32, m, or empty: a row with ``travel < expire[i]`` holds the K
        nearest of its first ``tier`` in its first K entries (in its last ranking's order,
        which Algorithm 1 sums in), so it is not ranked: only the distance of its entry K
        (its (K+1)-th then, an agent of the tier farther than all K now) is taken, to prove
        that no agent beyond the tier is nearer. ``travel`` (m) adds up, over the steps
        since the lists were built, the farthest any agent can move in a step; no distance
        changes by more than twice that, so a gap ``g`` after the K-th holds while travel
        grows by less than ``g / 4``. A held row whose K neighbours' velocities vanish
        (Algorithm 1's fallback needs the (K+1)-th itself) is ranked after all. Written for
        every row that was ranked whole (0 where nothing can be promised).
    k : int, K; mu : float, 1/s; tol : float, Algorithm 1's relative tolerance.
    cell_start, cell_items, cell_key, table, origin, dims, inv_h, margin : the grid of
        ``g`` (dense or sparse, see ``biosteer.neighbours.grid_kernels``), searched for
        a row whose list cannot be proven to hold its K + 1 nearest.
    curvature : (n, d - 1) float, 1/m, written.
    keep : bool, also write ``chosen`` (n, K) (the K nearest slots), ``theta`` (n,)
        (contrast), ``fallback`` (n,), ``defined`` (n,) and ``extra`` (n,) (the (K+1)-th slot
        where Algorithm 1 used it, else -1).
    rows : (n,) int, or empty: keep only the slots with ``rows[i] >= 0``, in row
        ``rows[i]`` of those arrays (a few agents of a huge flock).
    noise_key : uint64, the step's key of the turning noise (``keyed_normals.step_key``).
    sigma : float, rad/s, > 0 with turning noise: the rate ``sigma * xi`` is added as
        ``with_turning_noise`` adds it, ``curvature + rate / speed``, ``xi`` the slot's
        agent's keyed normals (``large_noise.keyed_normal``), drawn here, where they are
        used: no array of them is written and read back.
    big : float, the law's sums' grid (``large_sums.exact_grid`` of K + 1 terms bounded by
        the fastest speed, or by 1 with one speed for all, which the sums then leave out):
        each neighbour's term rounded to it, so a row's sums are the same bits in any order.
    grids : (4,) float, the flock's sums' grids (``large_sums.exact_sums``).
    nchunk : int, work units.

    Returns
    -------
    (nchunk, N_SUMS) float, per chunk (see ``N_SUMS``, ``large_sums.flock_sums``); column
    ``STRAYED`` is the chunk's largest ``delta_i`` (0 when ``ref`` is empty), the next step's
    ``dmax`` less its move.
    """
    n, d = position.shape
    m = lists.shape[1]
    sp = 1 if speed.shape[0] == n else 0
    kq = min(k + 1, n - 1)
    can_widen = k + 1 <= n - 1
    holds = expire.shape[0] == n and tier > kq
    track = ref.shape[0] == n
    noisy = sigma > 0
    some = rows.shape[0] == n
    nchunk = max(min(n, nchunk), 1)
    per = (n + nchunk - 1) // nchunk
    sums = np.zeros((nchunk, N_SUMS))
    # in locals: the loop's stores could alias the arrays, so they would be loaded each time
    cen0, cen1, cen2 = centre[0], centre[1], centre[2]
    sh0, sh1, sh2 = shift[0], shift[1], shift[2]
    # one speed for all: the curvature's factors mu / nu and sigma / nu once
    gain0 = mu / speed[0]
    kick0 = sigma / speed[0]
    for ch in nb.prange(nchunk):
        i0 = ch * per
        i1 = min(n, i0 + per)
        d2s = np.empty(m)
        sl = np.empty(m, dtype=np.int64)
        wide = np.empty((1, kq), dtype=np.int64)
        seed = np.empty((1, kq), dtype=np.int64)
        no_stamp = np.empty(0, dtype=np.int32)
        no_key = np.empty((0, kq))
        held_terms = np.empty((d + 1, LANES))
        lanes = np.zeros((2 * d + 2, LANES))
        acc_fallback = 0.0
        n_unproven = 0.0
        strayed = 0.0
        vel0 = vel1 = vel2 = 0.0
        for i in range(i0, i1):
            x0 = position[i, 0]
            x1 = position[i, 1]
            x2 = position[i, 2] if d == 3 else 0.0
            q = spill_row(lists, spilled, rel, i)
            base = i if rel else 0
            # held rows are not ranked (expire); others rank the tier, then maybe the list
            held = holds and travel < expire[i]
            proven = False
            ranked = -1
            own = 0.0
            limit = bound[i, 0]
            if track:
                e0 = x0 - cen0 - ref[i, 0] - sh0
                e1 = x1 - cen1 - ref[i, 1] - sh1
                e2 = x2 - cen2 - ref[i, 2] - sh2 if d == 3 else 0.0
                own = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                strayed = max(strayed, own)
            if held:
                for t in range(kq):
                    sl[t] = lists[i, t] + base if q < 0 else spill[q, t]
                proven = _proves(dist2(position, sl[kq - 1], x0, x1, x2), limit, own, dmax,
                                 slop)
                ranked = kq if proven else -1
            for stage in range(0 if not proven else 2, 2):
                lo, hi = (0, tier) if stage == 0 else (tier, m)
                if lo >= hi:
                    continue
                # last step's order usually still holds with a margin: checked on the way,
                # in registers and without branches (the insertion sort's loads and
                # compares cost 15 ns per agent even on sorted rows)
                ordered = _row_distances(lists, spill, q, i, base, lo, hi, x0, x1, x2, position,
                                         d2s, sl)
                moved = _rank(d2s, sl, ids, max(lo, 1), lo if ordered else hi)
                if stage == 0 and moved:
                    _keep_ranked(lists, spill, q, i, base, hi, sl)
                proven = _proves(d2s[kq - 1], bound[i, stage], own, dmax, slop)
                if proven or hi == m:
                    ranked = hi if proven else -1
                    break
            if holds and ranked != kq:
                # ranked whole (the first tier sorted): hold the first K while the gap after
                # the K-th allows; nothing after a search of the whole list or the grid (the
                # tier in ``lists`` is then not the nearest)
                promise = 0.0
                if ranked == tier:
                    r_out = math.sqrt(d2s[kq - 1])
                    gap = r_out - math.sqrt(d2s[kq - 2]) - (2.0 * slop + 1e-12 * r_out)
                    if gap > 0.0:
                        promise = (travel + 0.25 * gap) * DOWN32
                expire[i] = promise
            if not proven:
                n_unproven += 1.0
                # the first K + 1 of the list, sorted by their distance now, bound the search
                # (the whole list's farthest would search twice the area)
                decode(lists, spill, spilled, rel, i, seed, 0)
                knn_range(i, i + 1, kq, seed, position, ids, cell_start, cell_items, cell_key,
                          table, origin, dims, inv_h, margin, grid_shift,
                          dmax + slop + grid_slop, wide, no_key, i, no_stamp)
                for t in range(kq):
                    sl[t] = wide[0, t]
            # Algorithm 1 on the K nearest, then the K + 1 nearest if their mean vanishes
            width = k
            while True:
                v0 = 0.0
                v1 = 0.0
                v2 = 0.0
                # each term on a grid so fine that the sums are exact: the same bits in any
                # order (``(x + big) - big``, see ``large_sums``); one speed for all is a
                # common factor, left out
                scale = 0.0 if sp else float(width)
                for t in range(width):
                    j = sl[t]
                    if d == 3:
                        f0, f1, f2 = tangent(frame, j)
                    else:
                        f0 = frame[j, 0, 0]
                        f1 = frame[j, 0, 1]
                        f2 = 0.0
                    if sp:
                        nu = speed[j]
                        v0 += (nu * f0 + big) - big
                        v1 += (nu * f1 + big) - big
                        if d == 3:
                            v2 += (nu * f2 + big) - big
                        scale += (nu + big) - big
                    else:
                        v0 += (f0 + big) - big
                        v1 += (f1 + big) - big
                        if d == 3:
                            v2 += (f2 + big) - big
                # sums, not means: the direction and the test ``norm <= tol * scale`` do
                # not depend on the common factor (round-off aside), and each division is
                # ~4 ns of a row (perf: 10^6 agents, 2D, 9 divisions in a row's chain)
                norm = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
                if width == k:
                    fell_back = norm <= tol * scale
                    if fell_back and can_widen:
                        if held and proven:
                            # a held row's entry K is only farther than its K nearest: rank
                            # the tier for the (K+1)-th (proven, as entry K was)
                            _rank_tier(lists, spill, q, i, base, tier, x0, x1, x2, position,
                                       d2s, sl, ids)
                        width = k + 1
                        continue
                break
            ok = norm > tol * scale
            inv = 1.0 / norm if ok else 0.0
            v0 = v0 * inv
            v1 = v1 * inv
            v2 = v2 * inv
            nu_i = speed[i] if sp else speed[0]
            gain, kick = (mu / nu_i, sigma / nu_i) if sp else (gain0, kick0)
            if d == 3:
                t0, t1, t2 = tangent(frame, i)
                y0, y1, y2, z0, z1, z2 = normals(frame, i)
                dot = t0 * v0 + t1 * v1 + t2 * v2
                tr = y0 * v0 + y1 * v1 + y2 * v2
                curvature[i, 1] = (z0 * v0 + z1 * v1 + z2 * v2) * gain
            else:
                t0 = frame[i, 0, 0]
                t1 = frame[i, 0, 1]
                t2 = 0.0
                dot = t0 * v0 + t1 * v1
                tr = -t1 * v0 + t0 * v1
            curvature[i, 0] = tr * gain
            if noisy:
                first = np.uint64(ids[i]) * np.uint64(d - 1)
                for b in range(d - 1):
                    xi = keyed_normal(noise_key, first + np.uint64(b))
                    curvature[i, b] = curvature[i, b] + xi * kick
            contrast = 1.0 - dot
            acc_fallback += 1.0 if fell_back else 0.0
            # exact sums (see ``exact_sums``): the same bits in any order of the slots
            u = (i - i0) % LANES
            held_terms[0, u] = contrast
            held_terms[1, u] = t0
            held_terms[2, u] = t1
            if d == 3:
                held_terms[3, u] = t2
            if u == LANES - 1 or i == i1 - 1:
                add_lanes(held_terms, u + 1, d + 1, lanes, grids)
            if sp:  # else the tangents' sum times the speed
                vel0 += nu_i * t0
                vel1 += nu_i * t1
                vel2 += nu_i * t2
            r = rows[i] if some else i
            if keep and r >= 0:
                if held and proven:
                    # held in their last ranking's order: today's, for the record only
                    ordered = _row_distances(lists, spill, q, i, base, 0, kq, x0, x1, x2,
                                             position, d2s, sl)
                    _rank(d2s, sl, ids, 1, 1 if ordered else kq)
                for t in range(k):
                    chosen[r, t] = sl[t]
                theta[r] = contrast
                fallback[r] = fell_back
                defined[r] = ok
                extra[r] = sl[k] if width > k else -1
        # the lanes' sums on the grids: exact in any order; first grids, then the rests
        for a in range(d + 1):
            for part in range(2):
                total = 0.0
                for u in range(LANES):
                    total += lanes[2 * a + part, u]
                sums[ch, (0 if a == 0 else 2 + a) if part == 0 else REST + a] = total
        sums[ch, 1] = n_unproven
        sums[ch, 2] = acc_fallback
        sums[ch, 6] = vel0
        sums[ch, 7] = vel1
        sums[ch, 8] = vel2
        sums[ch, STRAYED] = strayed
    return sums


@nb.njit(cache=True, error_model="numpy", inline="always")
def scatter_state_row(s, a, position, frame, speed, curvature, out_position, out_frame,
                      out_speed, out_curvature):
    """Slot ``s``'s position, frame, speed and curvature written at agent index ``a`` (the
    state part of every engine's snapshot scatter; inlined, so no call counts references).
    ``frame`` and ``speed`` as the engine keeps them (see ``tva_controls``); ``out_frame``
    (n, d, d) gets whole frames."""
    d = position.shape[1]
    for b in range(d):
        out_position[a, b] = position[s, b]
    write_frame(frame, s, out_frame, a)
    for b in range(d - 1):
        out_curvature[a, b] = curvature[s, b]
    if speed.shape[0] == position.shape[0]:
        out_speed[a] = speed[s]
    else:
        out_speed[a] = speed[0]


@nb.njit(cache=True, parallel=True, error_model="numpy")
def scatter_snapshot(ids, position, frame, speed, curvature, chosen, extra, theta, fallback,
                     defined, out_position, out_frame, out_speed, out_curvature, used, out_theta,
                     out_fallback, out_defined):
    """The state and diagnostics of every slot written at its agent index ``ids[s]``.

    chosen : (n, K) slots; extra : (n,) slot or -1; used : (n, K_max + 1) int, written with
    agent indices: the K nearest, then the (K+1)-th where Algorithm 1 used it, -1 elsewhere.
    The other ``out_*`` arrays have the shapes of their inputs.
    """
    n = position.shape[0]
    k = chosen.shape[1]
    width = used.shape[1]
    for s in nb.prange(n):
        a = ids[s]
        scatter_state_row(s, a, position, frame, speed, curvature, out_position, out_frame,
                          out_speed, out_curvature)
        out_theta[a] = theta[s]
        out_fallback[a] = fallback[s]
        out_defined[a] = defined[s]
        for t in range(k):
            used[a, t] = ids[chosen[s, t]]
        for t in range(k, width):
            used[a, t] = -1
        if extra[s] >= 0:
            used[a, k] = ids[extra[s]]
