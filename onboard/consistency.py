"""Model consistency from the filter's own innovations (issue #18): does the gain fit the aircraft?

The fixed-gain filter predicts each measurement from its state before the step; the innovation
ν_k = Δy_k − C X̂_k (onboard.filter) has, when the gain's model, trim and actuator map are the
aircraft's, the covariance S that the error system of the running filter gives
(onboard.error_model.InnovationModel: S = C P∞ Cᵀ + R at the step's turbulence estimate σ_w²).
With the wrong aircraft, a wrong actuator sign or channel order, the innovations are larger than
S says, biased, or both. The standard check (Bar-Shalom, Li & Kirubarajan, *Estimation with
Applications to Tracking and Navigation*, 2001, §5.4): the normalised innovation squared per
measurement group g (position, attitude, rates, airspeed), per dimension::

    q_{g,k} = ν_{g,k}ᵀ S_gg⁻¹ ν_{g,k} / m_g        (χ²_{m_g} / m_g under the model: mean 1)

and its mean over a window of the last ``window_s`` seconds of filter steps, accumulated over the
straight stretches (the first ``skip_s`` of each segment left out: the rigid-body states restart
there). The verdict compares each group's windowed mean with its bound::

    ratio = max_g  q̄_g / b_g;   mismatch when ratio > 1, until it falls below ``clear_ratio``

The windowed mean is not χ²-distributed: the innovations of a fixed-gain filter at 50 Hz are
strongly correlated from step to step (the model's own lag-1 correlation Λ_ii / S_ii is 0.9 on
the rates), and the model leaves out what the total covariance's empirical floor covers (the θ
draw's trim, the ZOH/Galerkin residuals, the along-track position drift). So the bounds are not
χ² quantiles but are fitted (bench/consistency_fit.py) on matched training flights (the MTD in
sitl, θ drawn from Table 5, none to severe turbulence, seeds 900–902), and scored on held-out
matched and mismatched flights (bench/consistency.py). A gain may carry its own, fitted on
flights of its aircraft (ConsistencyConfig.for_gain). The position group is reported and not
judged: its windowed NIS on matched flights (up to 77) is as large as on mismatched ones.

A wrong actuator sign or channel order can hide from the NIS (the wind states absorb it): the
rival maps of onboard.actuator_check are tested against the map in use, pairwise, and a rival
that explains the motion better than it is a mismatch too: by a sequential test, Page's CUSUM of
each rival's per-step log-likelihood ratio per group (attitude, rates, airspeed; onboard.
actuator_check), accumulated over all checked time across segments (the NIS's steps: from
``skip_s`` into each segment on), whose ratio to its fitted bound enters the verdict like a
group's (``actuator_evidence`` of the rows: the largest over the groups); and by the windowed
z of a full window (z above its bound). The sequential test needs no full window: a wrong map
whose inputs move is flagged as soon as its evidence passes the bound, where a window test
waits ``skip_s`` + ``window_s``.

The statistics are summed in chunks of ``update_every_steps`` (25 steps, 0.5 s at 50 Hz): a
step stores its innovation, a chunk's steps are taken at once (vectorised), and the state a row
carries (the windowed NIS, the verdict) is the last chunk's; the window is the ring of the last
⌈window_s · rate / 25⌉ chunks with a used step.

Whiteness: the lag-1 correlation of the standardised innovations e = ν / √diag S over the
window, per group, Σ e_k·e_{k−1} / Σ e_k², beside the model's own (Σ Λ_ii / S_ii / m_g): reported,
not judged (the bench shows why: the autopilot closes the loop through the same states).

The turbulence estimate is not fitted to the innovations (it comes from the airspeed's
high-passed variance, onboard.turbulence), so excess innovations are not absorbed as "more
turbulence": S rises with σ_w², and σ_w² does not rise with a mismatch.

numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from onboard.actuator_check import ActuatorCheck
from onboard.error_model import InnovationModel

Array = NDArray[np.float64]

#: The measurement groups, by the gain's measurement order [X (3), Θ (3), ω (3), V_a].
GROUPS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("position", (0, 1, 2)),
    ("attitude", (3, 4, 5)),
    ("rates", (6, 7, 8)),
    ("airspeed", (9,)),
)
GROUP_NAMES = tuple(g for g, _ in GROUPS)
#: The gain metadata's ``extra`` key for its own bounds (ConsistencyConfig.for_gain).
GAIN_BOUNDS_KEY = "consistency_bounds"
#: The rival actuator maps of onboard.actuator_check, by key (JSON lines' ``actuator_z``).
ACTUATOR_KEYS = ("aileron_sign", "elevator_sign", "rudder_sign", "swap_aileron_rudder",
                 "swap_aileron_elevator", "swap_elevator_rudder")  # fmt: skip
#: The groups each rival's CUSUM runs on (onboard.actuator_check; the position is not judged).
CUSUM_GROUPS = ("attitude", "rates", "airspeed")
#: The smallest CUSUM bound a fit gives (a group a rival does not reach: its matched G is 0).
CUSUM_FLOOR = 50.0
#: The MTD gain's CUSUM bounds (bench/consistency_fit.py on its 24 training flights, seeds 900–902:
#: 2.5 × the largest G at a chunk's end, rounded up, at least CUSUM_FLOOR; why 2.5: its
#: docstring), per rival (ACTUATOR_KEYS) and group (CUSUM_GROUPS).
CUSUM_BOUNDS_MTD: tuple[tuple[float | None, ...], ...] = (
    (860.0, 26000.0, 50.0),  # aileron sign reversed (largest matched G: 342, 10074, 0)
    (4200.0, 3800.0, 740.0),  # elevator sign reversed (1662, 1515, 293)
    (2100.0, 22000.0, 50.0),  # rudder sign reversed (827, 8712, 0)
    (930.0, 32000.0, 50.0),  # aileron and rudder swapped (369, 12433, 0)
    (980.0, 29000.0, 680.0),  # aileron and elevator swapped (391, 11349, 270)
    (4100.0, 33000.0, 770.0),  # elevator and rudder swapped (1613, 12834, 304)
)


@dataclass(frozen=True)
class ConsistencyConfig:
    """The consistency monitor's settings (module docstring). Bounds: the windowed mean NIS per
    dimension above which a group is a mismatch (None: reported, not judged). Defaults: 1.5
    times the largest 20 s window of 24 training flights (the MTD in sitl, θ drawn from
    Table 5, passes and box × none/light/moderate/severe × seeds 900–902, 180 s; the shipped
    gain): attitude 3.97, rates 27.9, airspeed 3.32, rounded up. bench/consistency.py scores
    them on other flights (seeds 1000+)."""

    enabled: bool = True
    window_s: float = 20.0
    min_window_s: float = 5.0  # no verdict ("checking") before the window holds this much
    skip_s: float = 3.0  # the first seconds of each segment are not used
    clear_ratio: float = 0.7  # a mismatch clears when the ratio falls below this
    invalidate: bool = True  # mismatch rows are invalid (else: reported only)
    bound_position: float | None = None
    bound_attitude: float | None = 6.0
    bound_rates: float | None = 42.0
    bound_airspeed: float | None = 5.0
    update_every_steps: int = 25  # the chunk: steps summed at once, the state made anew, S⁻¹ checked
    # the paired tests of the actuator map (onboard.actuator_check)
    actuator_check: bool = True
    actuator_min_energy: float = 3.0
    # per rival map (ACTUATOR_KEYS order), the z above which a decided window trips (None: not
    # judged): 1.5 × the largest decided window of the 24 training flights, at least 0.1
    # (bench/consistency_fit.py: aileron 0.165, rudder −0.30, the swaps 1.48 / 0.85 / 0.89 at
    # windows of E ≈ 3, elevator 0.234)
    actuator_z_bounds: tuple[float | None, ...] = (0.25, 0.36, 0.1, 2.3, 1.3, 1.4)
    # the sequential test: per rival map (ACTUATOR_KEYS order) and group (CUSUM_GROUPS order), the
    # CUSUM G above which the rows are a mismatch (None: not judged): 2.5 × the largest G of the
    # 24 training flights, at least CUSUM_FLOOR (bench/consistency_fit.py; CUSUM_BOUNDS_MTD)
    actuator_cusum_bounds: tuple[tuple[float | None, ...], ...] = CUSUM_BOUNDS_MTD
    # the bound_* fields a config or the command line set: a gain's own bounds (for_gain) do
    # not override them
    explicit: frozenset[str] = frozenset()
    bounds_source: str = "defaults"  # "defaults", "gain file" (for_gain), with "+ config" when set

    def for_gain(self, extra: Mapping[str, object]) -> ConsistencyConfig:
        """These settings with the gain's own bounds (its metadata's ``extra`` key
        ``consistency_bounds``: {group: bound or None}, fitted on flights of its aircraft by
        bench/consistency_fit.py) for each group the config did not set. A malformed entry is
        ignored (the gain's checksum covers it, so it is the maker's, not the link's)."""
        own = extra.get(GAIN_BOUNDS_KEY)
        if not isinstance(own, Mapping):
            return self
        kw: dict[str, float | None] = {}
        for g in GROUP_NAMES:
            name = f"bound_{g}"
            if name in self.explicit or g not in own:
                continue
            v = own[g]
            if v is None:
                kw[name] = None
            elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
                kw[name] = float(v)
        own_z = own.get("actuator_z")
        zb: tuple[float | None, ...] | None = None
        if isinstance(own_z, Mapping):
            zb = tuple(
                _bound(own_z.get(k), b) for k, b in zip(ACTUATOR_KEYS, self.actuator_z_bounds, strict=True)
            )
        own_c = own.get("actuator_cusum")
        cb: tuple[tuple[float | None, ...], ...] | None = None
        if isinstance(own_c, Mapping):
            cb = tuple(
                tuple(_bound(row.get(g), d) for g, d in zip(CUSUM_GROUPS, dflt, strict=True))
                if isinstance(row := own_c.get(k), Mapping)
                else dflt
                for k, dflt in zip(ACTUATOR_KEYS, self.actuator_cusum_bounds, strict=True)
            )
        if not kw and zb is None and cb is None:
            return self
        src = "gain file" + (" + config" if self.explicit else "")
        if zb is not None:
            kw["actuator_z_bounds"] = zb  # type: ignore[assignment]
        if cb is not None:
            kw["actuator_cusum_bounds"] = cb  # type: ignore[assignment]
        return replace(self, bounds_source=src, **kw)  # type: ignore[arg-type]

    def bounds(self) -> dict[str, float | None]:
        return {
            "position": self.bound_position,
            "attitude": self.bound_attitude,
            "rates": self.bound_rates,
            "airspeed": self.bound_airspeed,
        }


def _bound(v: object, default: float | None) -> float | None:
    """A gain's bound entry: a positive finite number, or None (not judged); else the default."""
    if v is None:
        return None
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
        return float(v)
    return default


@dataclass(frozen=True)
class ConsistencyState:
    """What a row carries: the windowed mean NIS per group (None: the group is not measured or
    the window is empty), the verdict's ratio (None while checking), the window's and the whole
    run's filter-step time (s), the lag-1 correlation per group, and the status: "checking",
    "consistent" or "mismatch"; ``reason`` the mismatch's reason text."""

    nis: tuple[float | None, ...]
    ratio: float | None
    window_s: float
    checked_s: float
    lag1: tuple[float | None, ...]
    status: str
    reason: str | None = None
    actuator_z: tuple[float | None, ...] = ()  # per rival map (ACTUATOR_KEYS): z of a decided window
    actuator_energy: tuple[float, ...] = ()  # per rival map: the window's mean E_h (onboard.actuator_check)
    # per rival map: the sequential test's largest G_{h,b} / bound over the groups (None: not judged)
    actuator_evidence: tuple[float | None, ...] = ()

    def nis_dict(self) -> dict[str, float | None]:
        return dict(zip(GROUP_NAMES, self.nis, strict=True))


class ConsistencyMonitor:
    """The windowed NIS of one filter's innovations and the verdict (module docstring)."""

    def __init__(self, model: InnovationModel | None, n_y: int, rate_hz: float, cfg: ConsistencyConfig,
                 q_m: float, actuators: ActuatorCheck | None = None) -> None:  # fmt: skip
        self.cfg = cfg
        act = actuators if cfg.actuator_check and actuators is not None and actuators.available else None
        self._act = act
        self._n_act = act.n if act is not None else 0
        self._act_names = act.names if act is not None else []
        self.max_actuator_z: list[float | None] = [None] * self._n_act
        self.available = cfg.enabled  # (and, at a step, an error model: start_segment's)
        self._model = model
        self.had_model = model is not None
        self._q_m = q_m
        self._period = 1.0 / rate_hz
        self._n_y = n_y
        self._groups = [(name, [i for i in idx if i < n_y]) for name, idx in GROUPS]
        self._active = [j for j, (_, idx) in enumerate(self._groups) if idx]
        bounds = cfg.bounds()
        self._bounds = [bounds[name] for name, _ in self._groups]
        self._n_win = max(1, round(cfg.window_s * rate_hz))
        self._n_min = max(1, round(cfg.min_window_s * rate_hz))
        self._skip = cfg.skip_s
        ng = len(GROUPS)
        # The steps are taken in chunks of N (update_every_steps): a step stores its ν and Δu;
        # every N steps (and at a segment's start, a restart, the summary) the chunk's sums go
        # into a ring of the window's chunks, and the state the rows carry is made anew (a row
        # carries the state of the last chunk: the verdict moves every N steps, 0.5 s at 50 Hz).
        # Chunk sums: q_g, e_k·e_{k−1}, e_k² of each group; D_h, E_h of each rival map.
        n_chunk = self._chunk = max(1, int(cfg.update_every_steps))
        # the sequential test (onboard.actuator_check): G per (group, rival), its largest value at
        # a chunk's end, the bounds; the groups' index ranges [a, b) (those measured)
        self._cblocks = [(j, idx[0], idx[-1] + 1) for j, (name, idx) in enumerate(self._groups)
                         if idx and name in CUSUM_GROUPS]  # fmt: skip
        nb, k = len(self._cblocks), self._n_act
        self._cus = np.zeros((nb, k))
        self.max_cusum = np.zeros((nb, k))
        cbounds = cfg.actuator_cusum_bounds
        self._cbound = np.full((nb, k), np.nan)
        for b, (j, _, _) in enumerate(self._cblocks):
            ci = CUSUM_GROUPS.index(self._groups[j][0])
            for h in range(k):
                v = cbounds[h][ci] if h < len(cbounds) and ci < len(cbounds[h]) else None
                if v is not None and v > 0:
                    self._cbound[b, h] = v
        self._judged_b = np.array([self._bounds[j] is not None for j, _, _ in self._cblocks], dtype=bool)
        self._ev: list[float | None] | None = None  # _evidence's, of the CUSUMs as they are
        self._width = 3 * ng + 2 * self._n_act
        self._n_ring = max(1, -(-self._n_win // n_chunk))
        self._ring = np.zeros((self._n_ring, self._width))
        self._ring_n = np.zeros(self._n_ring)
        self._pos = 0
        self._sum = np.zeros(self._width)
        self._count = 0  # used steps in the window
        self._chunks = 0  # chunks in the ring since the last restart
        self._nu = np.zeros((n_chunk, n_y))
        self._du = np.zeros((n_chunk, 4))
        self._use = np.zeros(n_chunk, dtype=bool)
        self._has_du = np.zeros(n_chunk, dtype=bool)
        self._nb = 0  # steps in the chunk
        self._sw2 = 0.0
        self._w: Array | None = None
        self._w_at: float | None = None  # the σ_w² W was made at
        self._sd: Array | None = None
        self._lag_model: list[float | None] = [None] * ng
        self._prev_e: Array | None = None  # the standardised innovation of the last used step
        self._starts = np.array([idx[0] for _, idx in self._groups if idx], dtype=np.intp)
        self._dims = np.array([len(idx) for _, idx in self._groups if idx], dtype=np.float64)
        self._cols = np.array(self._active, dtype=np.intp)
        self._t0: float | None = None
        self.mismatch = False
        self.checked_steps = 0
        self.mismatch_steps = 0
        self.first_mismatch_checked_s: float | None = None
        self.max_nis: list[float | None] = [None] * ng
        self.max_ratio: float | None = None
        self.trips: dict[str, int] = {}
        self._reason = ""
        self._state = self._make_state(None)

    # -- events --------------------------------------------------------------------------
    def start_segment(self, t_s: float, model: InnovationModel | None) -> None:
        """A segment starts at boot time ``t_s`` with this error model's innovations (the
        altitude's; None: none for this gain, e.g. too many states): the last one's steps are
        taken, its first ``skip_s`` are not used, and the lag products do not span the segments."""
        self._flush()
        self._t0 = t_s
        self._prev_e = None
        if self._act is not None:
            self._act.reset()
        if model is not self._model:
            self._model = model
            self._w = None
        self.had_model = self.had_model or model is not None

    def restart(self) -> None:
        """The filter restarted (a reboot): the window empties (the verdict so far is kept in
        the run's summary)."""
        self._nb = 0
        self._ring.fill(0.0)
        self._ring_n.fill(0.0)
        self._sum.fill(0.0)
        self._count = self._pos = self._chunks = 0
        self._prev_e = None
        self._t0 = None
        self._cus.fill(0.0)
        self._ev = None
        if self._act is not None:
            self._act.reset()
        self.mismatch = False
        self._state = self._make_state(None)

    # -- steps ---------------------------------------------------------------------------
    def update(
        self, t_s: float, nu: Array | None, sigma_w2: float, du: Array | None = None
    ) -> ConsistencyState:
        """The filter step at boot time ``t_s`` had innovation ``nu`` (None: the monitored
        filter did not step) and inputs ``du`` (the rival actuator maps step on them); the
        state the row carries (the last chunk's)."""
        # (ν and Δu are finite: the estimator steps the filter on finite inputs only, from a
        # finite state)
        if nu is None or self._model is None or self._t0 is None:
            return self._state
        i = self._nb
        self._nu[i] = nu
        ok_du = du is not None
        self._has_du[i] = ok_du
        if ok_du:
            self._du[i] = du
        use = t_s - self._t0 >= self._skip
        self._use[i] = use
        if use:
            self.checked_steps += 1
        self._sw2 = sigma_w2
        self._nb = i + 1
        if self._nb == self._chunk:
            self._flush()
        if self._state.status == "mismatch":  # (the row this step gives is a mismatch row)
            self.mismatch_steps += 1
        return self._state

    def _flush(self) -> None:
        """The chunk's steps: their NIS, lag products and the rivals' D_h, E_h (vectorised;
        the rivals' recursion step by step), summed into the ring; the new state."""
        n = self._nb
        if not n:
            return
        self._nb = 0
        if self._model is None:
            return
        self._weights(self._sw2)
        w, sd = self._w, self._sd
        assert w is not None and sd is not None
        nu = self._nu[:n]
        use = self._use[:n]
        row = np.zeros(self._width)
        ng = len(GROUPS)
        cols = self._cols
        if self._act is not None:
            blocks = [(a, b) for _, a, b in self._cblocks]
            d, e = self._act.run(nu, w, self._du[:n], self._has_du[:n], blocks)
            # the window's z: the judged groups' sums (W of the judged groups)
            jb = self._judged_b
            du, eu = d[use], e[use]
            row[3 * ng : 3 * ng + self._n_act] = du[:, jb].sum(axis=(0, 1))
            row[3 * ng + self._n_act :] = eu[:, jb].sum(axis=(0, 1))
            self._cusum(du)
        used = int(use.sum())
        if used:
            nu_u = nu[use]
            q = (nu_u @ w) * nu_u  # ν_kᵀ W ν_k per component (W block diagonal, symmetric)
            row[cols] = np.add.reduceat(q, self._starts, axis=1).sum(axis=0) / self._dims
            es = nu / sd
            prev = np.vstack(
                [self._prev_e if self._prev_e is not None else np.full(self._n_y, np.nan), es[:-1]]
            )
            prev_use = np.concatenate([[self._prev_e is not None], use[:-1]])
            pair = use & prev_use  # lag products of consecutive used steps only
            if pair.any():
                prod = np.add.reduceat(es[pair] * prev[pair], self._starts, axis=1).sum(axis=0)
                sq = np.add.reduceat(es[pair] * es[pair], self._starts, axis=1).sum(axis=0)
                row[ng + cols] = prod
                row[2 * ng + cols] = sq
            self._push(row, used)
        last_used = np.flatnonzero(use)
        if last_used.size and last_used[-1] == n - 1:
            self._prev_e = (nu[-1] / sd).copy()
        elif n:
            self._prev_e = None if not use[-1] else self._prev_e
        self._state = self._make_state(self._verdict())

    def _cusum(self, d: Array) -> None:
        """The chunk's steps into the CUSUMs (actuator_check's docstring), vectorised: with
        T_i = Σ_{j≤i} D_j, G_n = T_n − min(−G_0, min_{1≤m≤n} T_m) (Lindley's recursion unrolled)."""
        if not d.shape[0]:
            return
        t = np.cumsum(d, axis=0)
        self._cus = t[-1] - np.minimum(-self._cus, t.min(axis=0))
        np.maximum(self.max_cusum, self._cus, out=self.max_cusum)
        self._ev = None

    def _evidence(self) -> list[float | None]:
        """Per rival, the largest G / bound over its judged groups (None: none judged); kept
        until the next chunk."""
        if self._ev is None:
            r = np.fmax.reduce(self._cus / self._cbound, axis=0) if self._cus.shape[0] else None
            self._ev = [None] * self._n_act if r is None else [None if x != x else x for x in r.tolist()]
        return self._ev

    def _weights(self, sigma_w2: float) -> None:
        """S⁻¹ of each group (block diagonal) and √diag S at this turbulence estimate; kept while
        σ_w² stays within 1 % (of itself, or 1e-4 m²/s²) of the one they were made at."""
        m = self._model
        assert m is not None
        made = self._w_at
        if self._w is not None and made is not None and abs(sigma_w2 - made) <= max(0.01 * made, 1e-4):
            return
        self._w_at = sigma_w2
        s = m.covariance(sigma_w2, self._q_m)
        lag_d = np.diag(m.lag1_covariance(sigma_w2, self._q_m))
        s_d = np.diag(s)
        n = s.shape[0]
        w = np.zeros((n, n))
        for j in self._active:
            idx = self._groups[j][1]
            a, b = idx[0], idx[-1] + 1  # (the groups are contiguous)
            w[a:b, a:b] = np.linalg.inv(s[a:b, a:b])
            self._lag_model[j] = float(np.mean(lag_d[a:b] / s_d[a:b]))
        self._w = w
        self._sd = np.sqrt(s_d)

    def _push(self, row: Array, used: int) -> None:
        """A chunk's sums into the ring of the window's chunks (the window's sums re-added from
        the ring: no drift)."""
        self._ring[self._pos] = row
        self._ring_n[self._pos] = used
        self._pos = (self._pos + 1) % self._n_ring
        self._chunks = min(self._chunks + 1, self._n_ring)
        self._sum = self._ring.sum(axis=0)
        self._count = int(self._ring_n.sum())

    def _verdict(self) -> tuple[float | None, str | None, str]:
        """(ratio, the group that sets it, its test: "nis", "z" or "cusum"); (None, None, "")
        while checking: the window holds less than ``min_window_s`` and no rival's evidence
        has passed its bound (the sequential test needs no window)."""
        best: float | None = None
        which, test = None, ""
        for h, r in enumerate(self._evidence()):
            if r is not None and (best is None or r > best):
                best, which, test = r, f"actuators: {self._act_names[h]}", "cusum"
        if self._count < self._n_min:
            return (best, which, test) if best is not None and best > 1.0 else (None, None, "")
        c = self._count
        for j in self._active:
            b = self._bounds[j]
            if b is None or not b > 0:
                continue
            r = float(self._sum[j]) / c / b
            if best is None or r > best:
                best, which, test = r, self._groups[j][0], "nis"
        zbs = self.cfg.actuator_z_bounds
        for h, z in enumerate(self._actuator_z()):
            zb = zbs[h] if h < len(zbs) else None
            if z is not None and zb is not None and zb > 0:
                r = z / zb
                if best is None or r > best:
                    best, which, test = r, f"actuators: {self._act_names[h]}", "z"
        return best, which, test

    def _actuator_energy(self) -> list[float]:
        """Each rival's mean E_h over the window."""
        c, k = self._count, self._n_act
        base = 3 * len(GROUPS) + k
        return [float(self._sum[base + h]) / c if c else 0.0 for h in range(k)]

    def _actuator_z(self) -> list[float | None]:
        """z_h = ΣD_h / ΣE_h of each rival over the window, where the window decides it (a full
        window, its mean E_h at least actuator_min_energy: onboard.actuator_check); None where
        not. (Shorter windows were not reliable on the training flights: a 5 s window of a
        matched flight reached z 0.24 on the elevator, full windows stayed below 0.)"""
        c, k = self._count, self._n_act
        if self._chunks < self._n_ring or c < 0.9 * self._n_win or not k:
            return [None] * k
        base = 3 * len(GROUPS)
        out: list[float | None] = []
        for h in range(k):
            e = float(self._sum[base + k + h])
            out.append(float(self._sum[base + h]) / e if e / c >= self.cfg.actuator_min_energy else None)
        return out

    def _make_state(self, verdict: tuple[float | None, str | None, str] | None) -> ConsistencyState:
        c = self._count
        ng = len(GROUPS)
        nis: list[float | None] = [None] * ng
        lag: list[float | None] = [None] * ng
        if c:
            for j in self._active:
                v = float(self._sum[j] / c)
                nis[j] = v
                mx = self.max_nis[j]
                if c >= self._n_min and (mx is None or v > mx):
                    self.max_nis[j] = v
                den = self._sum[2 * ng + j]
                lag[j] = float(self._sum[ng + j] / den) if den > 0 else None
        window = c * self._period
        checked = self.checked_steps * self._period
        az = tuple(self._actuator_z()) if self._n_act else ()
        ae = tuple(self._actuator_energy()) if self._n_act else ()
        ev = tuple(self._evidence()) if self._n_act else ()
        nt, lt = tuple(nis), tuple(lag)
        if verdict is None or verdict[0] is None:
            return ConsistencyState(nt, None, window, checked, lt, "checking", None, az, ae, ev)
        for h, z in enumerate(az):
            mz = self.max_actuator_z[h]
            if z is not None and (mz is None or z > mz):
                self.max_actuator_z[h] = z
        ratio, which, test = verdict
        assert ratio is not None and which is not None
        if self.max_ratio is None or ratio > self.max_ratio:
            self.max_ratio = ratio
        if ratio > 1.0:
            if not self.mismatch:
                self.trips[which] = self.trips.get(which, 0) + 1
            self.mismatch = True
            self._reason = self._reason_of(which, test, nis, az)
        elif ratio < self.cfg.clear_ratio:
            self.mismatch = False
        if not self.mismatch:
            return ConsistencyState(nt, ratio, window, checked, lt, "consistent", None, az, ae, ev)
        if self.first_mismatch_checked_s is None:
            self.first_mismatch_checked_s = checked
        return ConsistencyState(nt, ratio, window, checked, lt, "mismatch", self._reason, az, ae, ev)

    def _reason_of(self, which: str, test: str, nis: list[float | None], az: tuple[float | None, ...]) -> str:
        """The reason a mismatch row carries (the test that tripped it, held while latched)."""
        if which.startswith("actuators: "):
            name = which[len("actuators: ") :]
            h = self._act_names.index(name)
            better = f"{name} fits the motion better"
            if test == "cusum":
                with np.errstate(invalid="ignore"):
                    r = self._cus[:, h] / self._cbound[:, h]
                b = int(np.nanargmax(r))
                group = self._groups[self._cblocks[b][0]][0]
                g, gb = float(self._cus[b, h]), float(self._cbound[b, h])
                return (f"model mismatch: actuators, {better} (evidence {g:.0f} on the {group} "
                        f"against bound {gb:g})")  # fmt: skip
            z, zb = az[h], self.cfg.actuator_z_bounds[h]
            return f"model mismatch: actuators, {better} (z {z:.2f} against bound {zb:g})"
        j = GROUP_NAMES.index(which)
        return f"model mismatch: {which}, NIS {nis[j]:.1f} against bound {self._bounds[j]:g}"

    # -- the run's summary ----------------------------------------------------------------
    def _per_rival_group(self, a: Array) -> dict[str, dict[str, float | None]]:
        """{rival key: {group: value}} of a (groups × rivals) array (NaN: None)."""
        return {
            k: {self._groups[j][0]: (float(a[b, h]) if math.isfinite(a[b, h]) else None)
                for b, (j, _, _) in enumerate(self._cblocks)}
            for h, k in enumerate(ACTUATOR_KEYS[: self._n_act])
        }  # fmt: skip

    def _bounds_source(self) -> str:
        """Where the bounds came from: "defaults", "config", "gain file" (+ " + config")."""
        src = self.cfg.bounds_source
        return "config" if self.cfg.explicit and src == "defaults" else src

    def summary(self, gain_name: str, airframe: str) -> dict[str, object]:
        """The summary's "consistency" section: the verdict of the run, when the first
        mismatch came (in filter-step time), how long the rows were mismatched, the largest
        windowed NIS per group against its bound, and what to do about it."""
        self._flush()
        period = self._period
        if not self.available or not self.had_model:
            verdict = "not available"
        elif self.checked_steps * period < self.cfg.min_window_s:
            verdict = "not checked"
        elif self.first_mismatch_checked_s is not None:
            verdict = "model mismatch"
        else:
            verdict = "model consistent"
        out: dict[str, object] = {
            "verdict": verdict,
            "gain": gain_name,
            "airframe": airframe,
            "checked_s": self.checked_steps * period,
            "mismatch_s": self.mismatch_steps * period,
            "first_mismatch_checked_s": self.first_mismatch_checked_s,
            "window_s": self.cfg.window_s,
            "max_nis": dict(zip(GROUP_NAMES, self.max_nis, strict=True)),
            "max_ratio": self.max_ratio,
            "bounds": self.cfg.bounds(),
            "bounds_source": self._bounds_source(),
            "lag1_model": dict(zip(GROUP_NAMES, self._lag_model, strict=True)),
            "actuator_max_z": dict(zip(ACTUATOR_KEYS, self.max_actuator_z, strict=True))
            if self._n_act
            else None,
            "actuator_z_bounds": dict(zip(ACTUATOR_KEYS, self.cfg.actuator_z_bounds, strict=True))
            if self._n_act
            else None,
            # (to 0.1: the columnar replay's innovations differ from the record path's in the
            # last digits, and a bound is fitted from these to two significant digits)
            "actuator_max_cusum": self._per_rival_group(np.round(self.max_cusum, 1)) if self._n_act else None,
            "actuator_cusum_bounds": self._per_rival_group(self._cbound) if self._n_act else None,
            "trips": dict(self.trips),
        }
        if verdict == "model mismatch":
            out["suggestion"] = (
                f"the gain ({gain_name}, airframe {airframe}) does not fit this aircraft's motion: "
                "run this aircraft's own gain (--gain FILE, --airframe TOML), or make one "
                "(python -m offline_synth airframe, --from-jsbsim for a JSBSim model, then synth); "
                "check the gain's actuator map (channel order, signs) against the autopilot's outputs"
            )
        return out


def summary_line(section: Mapping[str, object]) -> str:
    """The one line a replay's text summary gives the verdict."""
    v = section.get("verdict")
    if v != "model mismatch":
        checked = _fmt_s(section.get("checked_s"))
        return f"model consistency: {v} (gain {section.get('gain')}, {checked} checked)"
    first = section.get("first_mismatch_checked_s")
    trips = section.get("trips")
    what = ", ".join(f"{k} ×{n}" for k, n in trips.items()) if isinstance(trips, dict) and trips else "?"
    return (
        f"model mismatch after {_fmt_s(first)} of straight flight ({what}), "
        f"{_fmt_s(section.get('mismatch_s'))} of rows invalid; {section.get('suggestion', '')}"
    )


def _fmt_s(v: object) -> str:
    return f"{v:.1f} s" if isinstance(v, (int, float)) and math.isfinite(v) else "n/a"
