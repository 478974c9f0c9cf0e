"""How a turn travels through a flock: arrival times, hops and the fitted exponent (SPEC section 6).

An ordered flock runs until ``t0``; then a few initiators turn by ``Delta`` (a scenario's first
``[[informed]]`` table with ``mode = "drive"``, ``relative = true``: ``start`` is ``t0`` and
``direction`` is ``Delta``). For every agent:

- ``arrival_time`` (s after ``t0``): the first time its heading has turned by ``|Delta| / 2``
  from its heading at ``t0`` (the angle between the two unit headings, so 2D and 3D alike;
  linear interpolation between records), NaN where the turn never arrived;
- ``hops``: its distance in edges from the nearest initiator on the symmetrised K-NN graph at
  ``t0`` (K from the result's ``law_k``), -1 where unreachable; ``distance`` (m) likewise;
- ``amplitude`` (rad): the largest angle its heading turned from its heading at ``t0``.

Fits. The delay of an agent is its arrival time less the initiators' median arrival time (the
initiators' own turn takes time too). Per hop ``h >= 1`` the median delay ``tau(h)`` is fitted
as ``tau ~ h^alpha`` on log axes (least squares; hops where fewer than half the agents were
reached are left out): ``alpha`` near 1 is linear, wave-like propagation (Attanasi et al.,
Nature Physics 10, 691, 2014), near 2 diffusive. The speed is the slope of ``h`` against
``tau(h)`` (hops/s, least squares) and the same for the median metric distance per hop (m/s).
Over seeds (``propagation_study``) each quantity is given as mean and standard deviation.

At scale (10^5-10^6 agents, the large engine) a run is not kept: ``TurnRecorder`` is the
run's recorder and keeps only the positions and headings at ``t0``, the running arrival times,
amplitudes and initiators (O(n) memory); hops come from one K-NN search and a breadth-first
search from all initiators at once, the per-hop medians from one sort (nothing quadratic).

``propagation_claim`` is the row of the reproduce claims table for the paper's motivating
claim ("starling flocks pass turns on at an almost constant speed; TVA conforms").
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from biosteer.analysis.claims import Claim
from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls
from biosteer.neighbours.knn import knn
from biosteer.scenarios.spec import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

ALPHA_LINEAR = 0.3
"""Linear propagation: a fitted alpha within this of 1 (so closer to 1 than to 2)."""
REACHED = 0.5
"""A hop enters the fits when at least this fraction of its agents was reached."""
REQUIRED = 0.9
"""Over seeds, the claim holds when it holds on at least this fraction of them."""


def turned_angle(tangent: FloatArray, reference: FloatArray) -> FloatArray:
    """Angle (rad, in [0, pi]) between each heading of ``tangent`` (T, n, d) and ``reference``
    (n, d)."""
    dot = np.clip(np.einsum("tij,ij->ti", tangent, reference), -1.0, 1.0)
    return np.arccos(dot)


def arrival_times(time: FloatArray, angle: FloatArray, level: float) -> FloatArray:
    """(n,) s: first time (interpolated) each column of ``angle`` (T, n) reaches ``level``,
    measured from ``time[0]``; NaN where it never does."""
    above = angle >= level
    first = np.argmax(above, axis=0)
    reached = above[first, np.arange(angle.shape[1])]
    out = np.full(angle.shape[1], np.nan)
    for i in np.nonzero(reached)[0]:
        k = first[i]
        if k == 0:
            out[i] = 0.0
            continue
        a0, a1 = angle[k - 1, i], angle[k, i]
        frac = (level - a0) / (a1 - a0) if a1 > a0 else 1.0
        out[i] = time[k - 1] + frac * (time[k] - time[k - 1]) - time[0]
    return out


def knn_hops(position: FloatArray, k: int, sources: IntArray) -> IntArray:
    """(n,) hops from the nearest of ``sources`` on the symmetrised K-NN graph; -1 if none."""
    n = position.shape[0]
    index, _ = knn(position, min(k, n - 1))
    rows = np.repeat(np.arange(n), index.shape[1])
    graph = coo_matrix((np.ones(rows.size), (rows, index.ravel())), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)
    # one search from all sources at once: (n,), not (len(sources), n)
    dist = dijkstra(graph, unweighted=True, indices=np.asarray(sources), min_only=True)
    return np.where(np.isfinite(dist), dist, -1).astype(np.int64)


def metric_distance(position: FloatArray, sources: IntArray) -> FloatArray:
    """(n,) m: distance from each agent to the nearest of ``sources``."""
    source = np.asarray(position)[np.asarray(sources)]
    _, nearest = cKDTree(source).query(position)
    return np.asarray(np.linalg.norm(position - source[nearest], axis=-1), dtype=float)


def _by_hop(hops: IntArray) -> tuple[IntArray, IntArray, IntArray]:
    """The hops ``h >= 1`` present, and for each the agents at it: ``order[start[i]:
    start[i + 1]]`` (one stable sort instead of a mask per hop)."""
    order = np.argsort(hops, kind="stable")
    sorted_hops = hops[order]
    first = int(np.searchsorted(sorted_hops, 1))
    order = order[first:]
    values, start = np.unique(sorted_hops[first:], return_index=True)
    return values, order, np.append(start, order.size)


def _lsq(x: FloatArray, y: FloatArray) -> float:
    """Slope of the least-squares line through (x, y); NaN with fewer than 2 distinct x."""
    if x.size < 2 or np.ptp(x) == 0:
        return math.nan
    return float(np.polyfit(x, y, 1)[0])


def per_hop(hops: IntArray, values: FloatArray, reached: NDArray[np.bool_]
            ) -> tuple[IntArray, FloatArray]:
    """The hops ``h >= 1`` where at least ``REACHED`` of the agents were reached, and the
    median of ``values`` over the reached agents of each."""
    out_h, out_v = [], []
    levels, order, start = _by_hop(hops)
    for i, h in enumerate(levels):
        at = order[start[i]:start[i + 1]]
        ok = reached[at]
        if ok.mean() >= REACHED:
            out_h.append(int(h))
            out_v.append(float(np.median(values[at[ok]])))
    return np.asarray(out_h, dtype=np.int64), np.asarray(out_v, dtype=float)


def fit_propagation(hops: IntArray, distance: FloatArray, delay: FloatArray
                    ) -> dict[str, float]:
    """``alpha`` (log-log slope of the median delay per hop), ``speed_hops`` (hops/s),
    ``speed`` (m/s) and ``alpha_metric`` (log-log slope over agents by metric distance)."""
    reached = np.isfinite(delay)
    h, tau = per_hop(hops, delay, reached)
    _, dist = per_hop(hops, distance, reached)
    good = tau > 0
    alpha = _lsq(np.log(h[good]), np.log(tau[good])) if good.sum() >= 3 else math.nan
    mask = reached & (distance > 0) & (delay > 0) & (hops >= 1)
    alpha_metric = _lsq(np.log(distance[mask]), np.log(delay[mask])) if mask.sum() >= 3 \
        else math.nan
    return {"alpha": alpha, "speed_hops": _lsq(tau, h.astype(float)),
            "speed": _lsq(tau, dist), "alpha_metric": alpha_metric,
            "reached_fraction": float(reached.mean())}


def turn_of(sc: Scenario) -> tuple[float, float]:
    """``(t0, Delta)`` of a turn-propagation scenario: its first ``[[informed]]`` table must
    drive its agents (``mode = "drive"``) by a relative ``direction``."""
    if not sc.informed or sc.informed[0].mode != "drive" or not sc.informed[0].relative:
        raise ValueError("informed: a turn-propagation scenario needs a first [[informed]] "
                         "table with mode = \"drive\" and relative = true (the initiators)")
    spec = sc.informed[0]
    return spec.start, spec.direction


def measure_turn(ds: xr.Dataset, t0: float, delta: float, k: int | None = None) -> xr.Dataset:
    """Per-agent ``arrival_time``, ``hops``, ``distance``, ``amplitude`` and ``initiator`` of a
    run with initiators (the ``informed`` diagnostic), the fits in the attributes (see the
    module docstring). ``k``: the K-NN graph's K (default the result's ``law_k``)."""
    if "informed" not in ds:
        raise ValueError("informed: the result has no informed agents (no [[informed]] table)")
    time = ds["time"].values
    start = int(np.searchsorted(time, t0 - 1e-9))
    if start >= time.size - 1:
        raise ValueError(f"t0: {t0:g} s is not before the end of the run ({time[-1]:g} s)")
    tangent = ds["tangent"].values[start:]
    angle = turned_angle(tangent, tangent[0])
    arrival = arrival_times(time[start:], angle, abs(delta) / 2)
    initiators = np.nonzero(ds["informed"].values[start:].any(axis=0))[0]
    return _measured(ds["position"].values[start], arrival, angle.max(axis=0), initiators,
                     t0, delta, ds.attrs, k, ds["agent"].values)


def _measured(position: FloatArray, arrival: FloatArray, amplitude: FloatArray,
              initiators: IntArray, t0: float, delta: float, attrs: Any, k: int | None,
              agent: Any = None) -> xr.Dataset:
    """``measure_turn``'s Dataset from the per-agent arrival times and amplitudes, the
    positions at ``t0`` and the initiators (the run's ``attrs`` give ``law_k``)."""
    k = int(attrs.get("law_k", 6) if k is None else k)
    hops = knn_hops(position, k, initiators)
    distance = metric_distance(position, initiators)
    delay = arrival - np.nanmedian(arrival[initiators])
    fits = fit_propagation(hops, distance, delay)
    out = xr.Dataset(
        {"arrival_time": ("agent", arrival, {"units": "s", "long_name":
                                             "time after t0 to turn by |Delta|/2 (NaN: never)"}),
         "hops": ("agent", hops, {"long_name": "hops from the nearest initiator, K-NN graph"}),
         "distance": ("agent", distance, {"units": "m",
                                          "long_name": "distance to the nearest initiator"}),
         "amplitude": ("agent", amplitude, {"units": "rad",
                                            "long_name": "largest turn after t0"}),
         "initiator": ("agent", np.isin(np.arange(hops.size), initiators))},
        coords={"agent": np.arange(hops.size) if agent is None else agent},
        attrs={**{a: attrs[a] for a in ("law", "scenario_name", "seed") if a in attrs},
               "t0": t0, "delta": delta, "k": k, "n_agents": int(hops.size), **fits})
    return out


class TurnRecorder:
    """A run's recorder that measures the turn as the run goes (``measure_turn``'s result,
    the same numbers, from ``finish``) and keeps only O(n): the positions and headings at
    the first record at or after ``t0``, the running arrival times, amplitudes and
    initiators (agents flagged by the ``informed`` diagnostic from ``t0`` on).

    Parameters
    ----------
    t0 : float, s, the start of the turn; delta : float, rad, its angle Delta.
    k : int, optional, the K-NN graph's K (default the run's ``law_k``).
    """

    def __init__(self, t0: float, delta: float, k: int | None = None) -> None:
        self.t0, self.delta, self.k = float(t0), float(delta), k
        self.level = abs(self.delta) / 2
        self._reference: FloatArray | None = None
        self._position: FloatArray | None = None
        self._records = 0
        self._last_time = math.nan

    def record(self, slot: int, state: AgentState, controls: Controls) -> None:
        """Take one record (``Recorder`` protocol): nothing is kept before ``t0``."""
        self._last_time = float(state.time)
        if state.time < self.t0 - 1e-9:
            return
        if "informed" not in controls.diagnostics:
            raise ValueError("informed: the run has no informed agents (no [[informed]] "
                             "table)")
        tangent = np.asarray(state.frame[:, 0], dtype=float)
        informed = np.asarray(controls.diagnostics["informed"].values, dtype=bool)
        if self._reference is None:
            self._reference = tangent.copy()
            self._position = np.array(state.position, dtype=float)
            self._time0 = self._prev_time = float(state.time)
            angle = turned_angle(tangent[None], self._reference)[0]
            self._arrival = np.where(angle >= self.level, 0.0, np.nan)
            self._amplitude = angle
            self._informed = informed.copy()
            self._prev_angle = angle
            self._records = 1
            return
        angle = turned_angle(tangent[None], self._reference)[0]
        now = float(state.time)
        new = np.nonzero(np.isnan(self._arrival) & (angle >= self.level))[0]
        if new.size:
            a0, a1 = self._prev_angle[new], angle[new]
            frac = np.ones(new.size)
            rising = a1 > a0
            frac[rising] = (self.level - a0[rising]) / (a1[rising] - a0[rising])
            self._arrival[new] = self._prev_time + frac * (now - self._prev_time) - self._time0
        np.maximum(self._amplitude, angle, out=self._amplitude)
        self._informed |= informed
        self._prev_angle, self._prev_time = angle, now
        self._records += 1

    def finish(self, attrs: Any) -> xr.Dataset:
        """``measure_turn``'s Dataset (``attrs``: the run's, for ``law_k`` and the names)."""
        if self._records < 2 or self._position is None:
            raise ValueError(f"t0: {self.t0:g} s is not before the end of the run "
                             f"({self._last_time:g} s)")
        initiators = np.nonzero(self._informed)[0]
        return _measured(self._position, self._arrival, self._amplitude, initiators,
                         self.t0, self.delta, attrs, self.k)

    def finish_with(self, attrs: Any, extra: xr.Dataset) -> xr.Dataset:
        """``finish``; the large engine's per-step traces (``extra``) are not needed."""
        return self.finish(attrs)


def propagation_study(sc: Scenario, seeds: Sequence[int], run: Callable[..., xr.Dataset],
                      *, stream: bool = True) -> xr.Dataset:
    """Run the turn-propagation scenario ``sc`` once per seed with ``run`` (e.g.
    ``biosteer.runs.run``) and measure each run (``measure_turn``). With ``stream`` (the
    default) ``run`` is called as ``run(case, recorder=TurnRecorder(t0, delta))`` and
    returns the measurement directly (no run is kept: any flock size); without it, as
    ``run(case)``, and its result is measured.

    Returns a Dataset over ``(seed, agent)`` (``arrival_time``, ``hops``, ``distance``,
    ``amplitude``, ``initiator``), the per-seed fits ``alpha``, ``speed_hops``, ``speed``,
    ``alpha_metric`` over ``seed``, and in the attributes each fit's mean and standard
    deviation over the seeds where it is defined (``alpha``, ``alpha_std``, ``alpha_seeds``:
    how many; a fit needs three hops each reached by at least ``REACHED`` of its agents),
    ``law``, ``k``, ``n_agents``, ``t0``, ``delta``.
    """
    t0, delta = turn_of(sc)
    per_seed = []
    for seed in seeds:
        case = replace(sc, seed=int(seed))
        if stream:
            per_seed.append(run(case, recorder=TurnRecorder(t0, delta)))
        else:
            per_seed.append(measure_turn(run(case), t0, delta))
    study = xr.concat(per_seed, dim=xr.DataArray(list(seeds), dims="seed", name="seed"),
                      combine_attrs="drop")
    attrs: dict[str, Any] = {"law": sc.law, "scenario_name": sc.name, "k": per_seed[0].attrs["k"],
                             "n_agents": sc.n_agents, "t0": t0, "delta": delta,
                             "seeds": len(per_seed)}
    for key in ("alpha", "speed_hops", "speed", "alpha_metric", "reached_fraction"):
        values = np.array([m.attrs[key] for m in per_seed], dtype=float)
        study[key] = ("seed", values)
        finite = values[np.isfinite(values)]
        attrs[key] = float(finite.mean()) if finite.size else math.nan
        attrs[f"{key}_std"] = float(finite.std(ddof=1)) if finite.size > 1 else math.nan
        attrs[f"{key}_seeds"] = int(finite.size)
    for name, value in sc.law_params.__dict__.items():
        if isinstance(value, int | float) and not isinstance(value, bool):
            attrs[f"law_{name}"] = value
    study.attrs = attrs
    return study


def median_by_hop(study: xr.Dataset, name: str = "arrival_time"
                  ) -> tuple[IntArray, FloatArray, FloatArray]:
    """Hops ``h >= 1`` and, per hop, the median over seeds of the per-seed medians of
    ``name`` and their spread (std). For ``arrival_time`` the values are delays (less the
    initiators' median) and a seed counts at a hop only where at least ``REACHED`` of its
    agents there were reached (the fits' rule); a hop is kept where half the seeds count."""
    hops = study["hops"].values
    values = study[name].values.astype(float)
    delays = name == "arrival_time"
    if delays:
        init = study["initiator"].values
        values = values - np.array([np.nanmedian(v[m]) for v, m in zip(values, init,
                                                                         strict=True)])[:, None]
    top = int(hops.max()) if hops.size else 0
    by_hop: dict[int, list[float]] = {}
    for v, hh in zip(values, hops, strict=True):
        levels, order, start = _by_hop(hh)
        for i, h in enumerate(levels):
            x = v[order[start[i]:start[i + 1]]]
            ok = np.isfinite(x)
            if ok.any() and (not delays or ok.mean() >= REACHED):
                by_hop.setdefault(int(h), []).append(float(np.median(x[ok])))
    hs, med, spread = [], [], []
    for h in range(1, top + 1):
        per = by_hop.get(h, [])
        if per and len(per) >= 0.5 * values.shape[0]:
            hs.append(h)
            med.append(float(np.median(per)))
            spread.append(float(np.std(per)))
    return np.asarray(hs, dtype=np.int64), np.asarray(med), np.asarray(spread)


def _describe(study: xr.Dataset) -> str:
    a = study.attrs
    return (f"{a['law']} (K = {a['k']}, n = {a['n_agents']}): alpha = {a['alpha']:.2f} +- "
            f"{a['alpha_std']:.2f} (fitted on {a['alpha_seeds']} of {a['seeds']} seeds), "
            f"{a['speed_hops']:.2f} hops/s = {a['speed']:.3f} m/s, the half-turn reached "
            f"{100 * a['reached_fraction']:.0f} % of the flock")


def propagation_claim(tva: xr.Dataset, ism: xr.Dataset | None = None) -> Claim:
    """The claims-table row of the paper's motivating claim, from ``propagation_study`` of
    ``tva-turn-propagation`` (and, beside it, of ``ism-turn-propagation``). Per seed the
    claim holds when TVA's alpha is defined (the half-turn reached three hops) and within
    ``ALPHA_LINEAR`` of 1; over seeds, on at least ``REQUIRED`` of them."""
    seeds = int(tva.attrs["seeds"])
    per_seed = tva["alpha"].values
    held = int(np.sum(np.isfinite(per_seed) & (np.abs(per_seed - 1) < ALPHA_LINEAR)))
    holds = held >= REQUIRED * seeds
    measured = (f"held on {held} of {seeds} seeds; " + _describe(tva)
                + ("" if ism is None else "; " + _describe(ism)))
    # the seed counts go in as fields where the Claim has them (they are being added)
    names = {f.name for f in dataclasses.fields(Claim)}
    counts: dict[str, Any] = {k: v for k, v in (("seeds", seeds), ("held", held))
                              if k in names}
    return Claim("tva-linear-propagation", "section 1 (motivation; Attanasi et al. 2014)",
                 "turning information travels at an almost constant speed (linear, not "
                 "diffusive); TVA conforms to this criterion",
                 f"arrival delay ~ hops^alpha, per seed: alpha fitted (three hops reached) "
                 f"and |alpha - 1| < {ALPHA_LINEAR} (alpha = 1 linear, 2 diffusive); on at "
                 f"least {REQUIRED:.0%} of the seeds",
                 measured, bool(holds), **counts)
