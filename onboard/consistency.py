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
χ² quantiles but come from a bench (bench/consistency.py): matched flights (the MTD in sitl,
θ drawn from Table 5, none to severe turbulence, seeds 900–902) set them; held-out matched and
mismatched flights score them. The position group is reported and not judged: its innovation on
matched flights is as large as on mismatched ones (the along-track drift; the bench shows it).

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
    update_every_steps: int = 25  # S⁻¹ at the turbulence estimate of every N-th step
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
        if not kw:
            return self
        src = "gain file" + (" + config" if self.explicit else "")
        return replace(self, bounds_source=src, **kw)  # type: ignore[arg-type]

    def bounds(self) -> dict[str, float | None]:
        return {
            "position": self.bound_position,
            "attitude": self.bound_attitude,
            "rates": self.bound_rates,
            "airspeed": self.bound_airspeed,
        }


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

    def nis_dict(self) -> dict[str, float | None]:
        return dict(zip(GROUP_NAMES, self.nis, strict=True))


class ConsistencyMonitor:
    """The windowed NIS of one filter's innovations and the verdict (module docstring)."""

    def __init__(self, model: InnovationModel | None, n_y: int, rate_hz: float,
                 cfg: ConsistencyConfig, q_m: float) -> None:  # fmt: skip
        self.cfg = cfg
        self.available = cfg.enabled  # (and, at a step, an error model: start_segment's)
        self._model = model
        self.had_model = model is not None
        self._q_m = q_m
        self._period = 1.0 / rate_hz
        self._groups = [(name, [i for i in idx if i < n_y]) for name, idx in GROUPS]
        self._active = [j for j, (_, idx) in enumerate(self._groups) if idx]
        bounds = cfg.bounds()
        self._bounds = [bounds[name] for name, _ in self._groups]
        self._n_win = max(1, round(cfg.window_s * rate_hz))
        self._n_min = max(1, round(cfg.min_window_s * rate_hz))
        self._skip = cfg.skip_s
        ng = len(GROUPS)
        self._buf = np.zeros((self._n_win, 3 * ng))  # per step: q_g, e_k·e_{k−1}, e_k² of each group
        self._sum = np.zeros(3 * ng)
        self._count = 0  # steps in the window
        self._pos = 0
        self._since_exact = 0
        self._k = 0  # steps since S⁻¹ was made
        self._w: Array | None = None
        self._sd: Array | None = None
        self._lag_model: list[float | None] = [None] * ng
        self._prev_e: list[float] | None = None
        # contiguous groups of the measurement vector: (group, first, end)
        self._slices = [(j, idx[0], idx[-1] + 1) for j, (_, idx) in enumerate(self._groups) if idx]
        assert all(list(self._groups[j][1]) == list(range(a, b)) for j, a, b in self._slices)
        self._t0: float | None = None
        self.mismatch = False
        self.checked_steps = 0
        self.mismatch_steps = 0
        self.first_mismatch_checked_s: float | None = None
        self.max_nis: list[float | None] = [None] * ng
        self.max_ratio: float | None = None
        self.trips: dict[str, int] = {}
        self._state = self._make_state(None)

    # -- events --------------------------------------------------------------------------
    def start_segment(self, t_s: float, model: InnovationModel | None) -> None:
        """A segment starts at boot time ``t_s`` with this error model's innovations (the
        altitude's; None: none for this gain, e.g. too many states): its first ``skip_s`` are
        not used, and the lag products do not span the segments."""
        self._t0 = t_s
        self._prev_e = None
        if model is not self._model:
            self._model = model
            self._w = None
        self.had_model = self.had_model or model is not None

    def restart(self) -> None:
        """The filter restarted (a reboot): the window empties (the verdict so far is kept in
        the run's summary)."""
        self._buf.fill(0.0)
        self._sum.fill(0.0)
        self._count = self._pos = 0
        self._prev_e = None
        self._t0 = None
        self.mismatch = False
        self._state = self._make_state(None)

    # -- steps ---------------------------------------------------------------------------
    def update(self, t_s: float, nu: Array | None, sigma_w2: float) -> ConsistencyState:
        """The filter step at boot time ``t_s`` had innovation ``nu`` (None: the monitored
        filter did not step); the state the row carries."""
        if nu is None or self._model is None or self._t0 is None or t_s - self._t0 < self._skip:
            return self._state
        self.checked_steps += 1
        if self._w is None or self._k >= self.cfg.update_every_steps:
            self._weights(sigma_w2)
        self._k += 1
        w, sd = self._w, self._sd
        assert w is not None and sd is not None
        if not math.isfinite(float(nu.sum())):
            return self._state
        q = ((w @ nu) * nu).tolist()
        e = (nu / sd).tolist()
        prev = self._prev_e
        self._prev_e = e
        ng = len(GROUPS)
        row = [0.0] * (3 * ng)
        for j, a, b in self._slices:
            row[j] = sum(q[a:b]) / (b - a)
            if prev is not None:
                ea = e[a:b]
                row[ng + j] = sum(x * y for x, y in zip(ea, prev[a:b], strict=True))
                row[2 * ng + j] = sum(x * x for x in ea)
        self._push(row)
        self._state = self._make_state(self._verdict())
        return self._state

    def _weights(self, sigma_w2: float) -> None:
        """S⁻¹ of each group (block diagonal) and √diag S at this turbulence estimate."""
        m = self._model
        assert m is not None
        s = m.covariance(sigma_w2, self._q_m)
        lag = m.lag1_covariance(sigma_w2, self._q_m)
        n = s.shape[0]
        w = np.zeros((n, n))
        for j in self._active:
            idx = self._groups[j][1]
            w[np.ix_(idx, idx)] = np.linalg.inv(s[np.ix_(idx, idx)])
            self._lag_model[j] = float(np.mean(np.diag(lag)[idx] / np.diag(s)[idx]))
        self._w = w
        self._sd = np.sqrt(np.diag(s))
        self._k = 0

    def _push(self, row: list[float]) -> None:
        """The step's values into the ring buffer, the window's sums kept (re-summed once per
        window length: no drift)."""
        old = self._buf[self._pos]
        if self._count == self._n_win:
            self._sum -= old
        else:
            self._count += 1
        r = np.asarray(row)
        self._buf[self._pos] = r
        self._sum += r
        self._pos = (self._pos + 1) % self._n_win
        self._since_exact += 1
        if self._since_exact >= self._n_win:
            self._sum = (
                self._buf[: self._count].sum(axis=0) if self._count < self._n_win else self._buf.sum(axis=0)
            )
            self._since_exact = 0

    def _verdict(self) -> tuple[float | None, str | None]:
        """(ratio, the group that sets it) of the window; (None, None) while checking."""
        if self._count < self._n_min:
            return None, None
        c = self._count
        best: float | None = None
        which = None
        for j in self._active:
            b = self._bounds[j]
            if b is None or not b > 0:
                continue
            r = float(self._sum[j]) / c / b
            if best is None or r > best:
                best, which = r, self._groups[j][0]
        return best, which

    def _make_state(self, verdict: tuple[float | None, str | None] | None) -> ConsistencyState:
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
        if verdict is None or verdict[0] is None:
            return ConsistencyState(tuple(nis), None, window, checked, tuple(lag), "checking")
        ratio, which = verdict
        assert ratio is not None and which is not None
        if self.max_ratio is None or ratio > self.max_ratio:
            self.max_ratio = ratio
        if ratio > 1.0:
            if not self.mismatch:
                self.trips[which] = self.trips.get(which, 0) + 1
            self.mismatch = True
        elif ratio < self.cfg.clear_ratio:
            self.mismatch = False
        if not self.mismatch:
            return ConsistencyState(tuple(nis), ratio, window, checked, tuple(lag), "consistent")
        self.mismatch_steps += 1
        if self.first_mismatch_checked_s is None:
            self.first_mismatch_checked_s = checked
        j = GROUP_NAMES.index(which)
        b = self._bounds[j]
        reason = f"model mismatch: {which}, NIS {nis[j]:.1f} against bound {b:g}"
        return ConsistencyState(tuple(nis), ratio, window, checked, tuple(lag), "mismatch", reason)

    # -- the run's summary ----------------------------------------------------------------
    def _bounds_source(self) -> str:
        """Where the bounds came from: "defaults", "config", "gain file" (+ " + config")."""
        src = self.cfg.bounds_source
        return "config" if self.cfg.explicit and src == "defaults" else src

    def summary(self, gain_name: str, airframe: str) -> dict[str, object]:
        """The summary's "consistency" section: the verdict of the run, when the first
        mismatch came (in filter-step time), how long the rows were mismatched, the largest
        windowed NIS per group against its bound, and what to do about it."""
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
        return (
            f"model consistency: {v} (gain {section.get('gain')}, {_fmt_s(section.get('checked_s'))} checked)"
        )
    first = section.get("first_mismatch_checked_s")
    nis = section.get("max_nis")
    bounds = section.get("bounds")
    worst = ""
    if isinstance(nis, dict) and isinstance(bounds, dict):
        ratios = {g: nis[g] / b for g, b in bounds.items() if b and nis.get(g) is not None}
        if ratios:
            g = max(ratios, key=lambda k: ratios[k])
            worst = f"; worst {g}: NIS {nis[g]:.1f} against bound {bounds[g]:g}"
    return (
        f"model mismatch after {_fmt_s(first)} of straight flight, {_fmt_s(section.get('mismatch_s'))} "
        f"of rows invalid{worst}; {section.get('suggestion', '')}"
    )


def _fmt_s(v: object) -> str:
    return f"{v:.1f} s" if isinstance(v, (int, float)) and math.isfinite(v) else "n/a"
