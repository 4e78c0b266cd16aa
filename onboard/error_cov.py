"""The total error covariance of the wind estimate, on the runtime's clock (issue #14).

The error system z_{k+1} = F z_k + w_k of the filter that runs (onboard.error_model) has
constant F and Q within a straight segment, so its covariance has a closed form there::

    P_k = P∞ + F^k (P_s − P∞) F^kᵀ,   P∞ = F P∞ Fᵀ + Q                 (discrete Lyapunov)

with P_s the covariance at the segment's start. The wind error's covariance, in the segment's
track frame, plus the model-error floor, rotated to NED::

    Σ_k = R_z(ψ_s) [ H P∞ Hᵀ + K G_k (P_s − P∞) G_kᵀ K + Σ_floor ] R_z(ψ_s)ᵀ,   G_k = H F^k

G_k is advanced every ``update_every_steps`` steps (G ← G F^N) and Σ held between updates: the
transient mostly decays, so holding it is conservative but for the first updates after a
restart from the prior, where it may dip to about 0.95 of the exact value between two updates;
a step costs a counter. Two more approximations: the Dryden gust states s are not rotated at a
segment start (the gust field is isotropic horizontally; their cross-covariance with the
carried wind error is what is lost), and a gain larger than ``max_states`` gets no error model
(its rows carry no total covariance and are not gated; a reduced gain of a filter over
``max_states`` gets none either: its ``n_states`` is the full count).
K = diag(κ_h, κ_h, κ_v) (``transient_inflation_h``, ``_v``) and the floor are the empirical
terms:

    Σ_floor = diag(a_h² + b_h² σ_w², a_h² + b_h² σ_w², a_v² + b_v² σ_w²)

fitted (coverage of ±1σ and ±2σ per turbulence level and component, with the horizontal RMS
of all valid rows in moderate turbulence held ≤ 0.42 m/s, no component's ±2σ below 0.89) on
64 training flights of 180 s (`passes` and `box`, seeds 900-907, θ drawn from Table 5, none to
severe turbulence, mean winds drawn) that the calibration bench (bench/calibration.py, seeds
1000+) does not fly: K = diag(1.50, 1.50, 0.38), a_h = 0.021, b_h = 0.036, a_v = 0.019 m/s,
b_v = 0.44 (per m/s of σ_w). Those are the MTD's: a gain may carry its own, fitted the same way
on training flights of its aircraft (bench/uncertainty_fit.py), in its metadata's ``extra`` key
``uncertainty_terms`` (UncertaintyConfig.for_gain: the six names above, numbers >= 0, and an
optional ``source`` string; anything else is refused, GainFileError); an explicit config key
(``[estimator]`` floor_h_mps ... transient_inflation_v, onboard.config) wins over the gain's.

(the θ bias beyond the gain's own gPC variance, the actuator and pitch-trim referencing of the
vertical, and the ZOH/Galerkin residuals the error model drops). The row's total covariance is
Σ_k plus the parametric one, Eq. (31c) (onboard.filter).

Events, all from onboard.estimator:
- start (first segment, or after the filter restarts): the prior. The mean wind is unknown,
  w̄ ~ N(0, σ₀² I), so block 0's ζ error is −(w̄ + d): Cov = σ₀² I + Cov(d); τ stationary.
- a new segment: P_s = P_k of the last one; over the gap Δ (the filter frozen) τ evolves and
  the truth's ζ moves by ∫ ω_c (g − d) dt (ErrorModel.gap); the ζ errors of every block and d are
  rotated into the new track frame (the filter rotates its ζ the same way); the rigid-body
  rows and columns are reset: zero in the higher blocks (the filter zeroes them, their truth is
  0), block 0 from the first sample (``rb_var``: the measured states' noise, the unmeasured
  ones' prior).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from onboard.error_model import ErrorModel, SensorNoiseModel, build_error_model, lowpass_cutoff_hz
from onboard.errors import GainFileError
from onboard.gain_file import GainFile
from onboard.turbulence import TurbulenceConfig

Array = NDArray[np.float64]

#: The model of each (gain, altitude bucket, noise, cutoff): a deterministic function of its key,
#: kept so that the filters of a run (and the runs of one process) build it once.
_MODELS: dict[tuple[object, ...], ErrorModel] = {}
_MAX_MODELS = 16
_ALT_STEP = math.log(1.25)  # altitude buckets: ±12 % in the Dryden lengths
#: The gain metadata's ``extra`` key for its own empirical terms (UncertaintyConfig.for_gain).
GAIN_TERMS_KEY = "uncertainty_terms"
#: The empirical terms (module docstring), each with the largest value a gain may carry: a floor
#: of 10 m/s or an inflation of 100 is no longer a model-error term but a broken fit.
TERM_LIMITS: dict[str, float] = {
    "floor_h_mps": 10.0,  # a_h, m/s
    "floor_h_per_turb": 10.0,  # b_h, per m/s of σ_w
    "floor_v_mps": 10.0,  # a_v, m/s
    "floor_v_per_turb": 10.0,  # b_v
    "transient_inflation_h": 100.0,  # κ_h
    "transient_inflation_v": 100.0,  # κ_v
}
TERM_NAMES = tuple(TERM_LIMITS)


@dataclass(frozen=True)
class UncertaintyConfig:
    """The total covariance's settings (module docstring). The empirical terms' defaults are the
    MTD's (fitted for bench/calibration.py's flights); a gain may carry its own (for_gain)."""

    noise: SensorNoiseModel = field(default_factory=SensorNoiseModel)
    turbulence: TurbulenceConfig = field(default_factory=TurbulenceConfig)
    prior_wind_sigma_mps: float = 10.0  # σ₀ of the unknown mean wind at the start (no airspeed)
    # With an airspeed at the start, the filter's mean wind starts at the wind triangle (air
    # velocity along the trim's direction): its error is the gust less the low-passed part, the
    # airspeed's noise and V times the sideslip's and α's error (this 1-σ, rad: 2°)
    triangle_angle_sigma_rad: float = 0.035
    mean_wind_walk_m2ps3: float = 1e-3  # q_m: the mean wind's random walk
    floor_h_mps: float = 0.021  # a_h
    floor_h_per_turb: float = 0.036  # b_h (per m/s of σ_w)
    floor_v_mps: float = 0.019  # a_v
    floor_v_per_turb: float = 0.44  # b_v
    transient_inflation_h: float = 1.50  # κ_h
    transient_inflation_v: float = 0.38  # κ_v
    update_every_steps: int = 25  # N
    # A row is valid only when the total horizontal 1-σ is below this (None: no such gate)
    converged_sigma_h_mps: float | None = 1.0
    altitude_m: float | None = None  # Dryden lengths at this height; None: above the local origin
    max_states: int = 1200  # larger gains: no total covariance (O(n³) at the first segment)
    # the TERM_NAMES a config or the command line set: a gain's own terms (for_gain) do not
    # override them
    explicit: frozenset[str] = frozenset()
    terms_source: str = "defaults"  # "defaults", "config", "gain file", "gain file + config"

    def terms(self) -> dict[str, float]:
        """The empirical terms in use, by TERM_NAMES."""
        return {k: float(getattr(self, k)) for k in TERM_NAMES}

    def for_gain(self, gain: GainFile) -> UncertaintyConfig:
        """These settings with the gain's own empirical terms (its metadata's ``extra`` key
        ``uncertainty_terms``: every TERM_NAMES number, fitted on flights of its aircraft by
        bench/uncertainty_fit.py, and an optional ``source`` string) for each term the config did
        not set. A gain without the key keeps these settings. A malformed entry (not an object,
        a term missing, unknown, not a number, negative, not finite or above its TERM_LIMITS)
        is refused: GainFileError, one line (exit 3). Unlike the consistency bounds, which a
        malformed entry leaves at their defaults, a wrong error bar is not a safe fallback."""
        own = gain_terms(gain.extra, gain.meta.airframe_name)
        src = "config" if self.explicit else "defaults"
        if own is None:
            return self if self.terms_source == src else replace(self, terms_source=src)
        kw: dict[str, Any] = {k: v for k, v in own.items() if k not in self.explicit}
        return replace(self, terms_source="gain file" + (" + config" if self.explicit else ""), **kw)


def gain_terms(extra: Mapping[str, object], airframe: str) -> dict[str, float] | None:
    """The six terms of a gain metadata's ``extra[GAIN_TERMS_KEY]`` (None: it has none),
    checked (UncertaintyConfig.for_gain); GainFileError naming the problem otherwise."""
    if GAIN_TERMS_KEY not in extra:
        return None
    own = extra[GAIN_TERMS_KEY]
    where = f"gain ({airframe}) metadata extra['{GAIN_TERMS_KEY}']"
    if not isinstance(own, Mapping):
        raise GainFileError(f"{where}: must be an object, got {type(own).__name__}")
    unknown = sorted(str(k) for k in own if k not in TERM_LIMITS and k != "source")
    if unknown:
        raise GainFileError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(TERM_NAMES)}, source)")
    missing = [k for k in TERM_NAMES if k not in own]
    if missing:
        raise GainFileError(f"{where}: missing {missing[0]!r}")
    if not isinstance(own.get("source", ""), str):
        raise GainFileError(f"{where}: 'source' must be a string")
    out: dict[str, float] = {}
    for k, hi in TERM_LIMITS.items():
        v = own[k]
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and 0.0 <= v <= hi
        if not ok:
            raise GainFileError(f"{where}: {k!r} must be a number in [0, {hi:g}], got {v!r}")
        out[k] = float(v)  # type: ignore[arg-type]
    return out


def model_for(gain: GainFile, cfg: UncertaintyConfig, altitude_m: float) -> ErrorModel:
    """The (cached) error model of ``gain`` at the altitude bucket of ``altitude_m``."""
    h = max(3.0, min(altitude_m, 305.0))
    bucket = round(math.log(h) / _ALT_STEP)
    key = (gain.meta.arrays_sha256, gain.n_states, bucket, cfg.noise, lowpass_cutoff_hz(gain))
    m = _MODELS.get(key)
    if m is None:
        if len(_MODELS) >= _MAX_MODELS:
            _MODELS.pop(next(iter(_MODELS)))
        m = _MODELS[key] = build_error_model(gain, cfg.noise, math.exp(bucket * _ALT_STEP), key[4])
    return m


def _rot(c: float, s: float) -> Array:
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class ErrorCovariance:
    """The noise-driven wind-error covariance of one filter (module docstring)."""

    def __init__(self, gain: GainFile, cfg: UncertaintyConfig) -> None:
        self.gain = gain
        self.cfg = cfg = cfg.for_gain(gain)  # the gain's own empirical terms, unless configured
        self.available = gain.n_states <= cfg.max_states
        self._model: ErrorModel | None = None
        self._p_s: Array | None = None  # P at the segment's start (None: from the prior next)
        self._d: Array | None = None  # P_s − P∞(σ_w² of the start)
        self._g: Array | None = None
        self._fn: Array | None = None  # F^N
        self._k = 0
        self._held: Array | None = None
        self._r = np.eye(3)
        self._t_last: float | None = None
        self._sw2_seg = 0.0
        self._alt = 76.0
        self._pending_gap_s = 0.0
        kh, kv = cfg.transient_inflation_h, cfg.transient_inflation_v
        self._k_diag = np.array([kh, kh, kv])
        self.sigma_h_mps = math.inf

    def summary(self) -> dict[str, object]:
        """The run summary's view: the empirical terms in use and where they came from."""
        own = self.gain.extra.get(GAIN_TERMS_KEY)
        fitted = own.get("source") if isinstance(own, Mapping) else None
        return {"terms": self.cfg.terms(), "terms_source": self.cfg.terms_source, "gain_terms_fit": fitted}

    @property
    def model(self) -> ErrorModel | None:
        """The error model of the current segment (None before the first, or not available)."""
        return self._model if self.available else None

    @property
    def fresh(self) -> bool:
        """No segment since the start or a reset: the next one starts from the prior."""
        return self._p_s is None

    def note_clock_restart(self, outage_s: float) -> None:
        """The autopilot rebooted and the wind states are carried: boot times restart, so the
        next segment's gap is the outage (the receive clock's; the few steps between the
        first sample and the next segment's start are left out: under a second)."""
        self._t_last = None
        self._pending_gap_s = outage_s

    def reset(self) -> None:
        """The filter restarted from zero: the next segment starts from the prior."""
        self._p_s = None
        self._held = None
        self.sigma_h_mps = math.inf

    def copy_from(self, other: ErrorCovariance) -> None:
        """The filter was re-seeded from ``other``'s filter (FilterPair.reseed): its error is
        other's now; propagated from here by this filter's own model."""
        if other._p_s is None or other._model is None or not self.available:
            self.reset()
            return
        self._alt = other._alt
        m = self._model = model_for(self.gain, self.cfg, self._alt)
        self._fn = np.linalg.matrix_power(m.F, self.cfg.update_every_steps)
        self._start_from(other.current(), other._r, other._sw2_seg, other._t_last, m.n_z)
        self._k = 0

    def current(self) -> Array:
        """P_k (n_z × n_z) now."""
        m, p_s, d = self._model, self._p_s, self._d
        assert m is not None and p_s is not None and d is not None
        fk = m.power(self._k)
        return m.steady(self._sw2_seg, self.cfg.mean_wind_walk_m2ps3) + fk @ d @ fk.T

    def _start_from(self, p: Array, r: Array, sw2: float, t_last: float | None, nz: int) -> None:
        m = self._model
        assert m is not None and p.shape == (nz, nz)
        self._p_s = p
        self._sw2_seg = sw2
        self._d = p - m.steady(sw2, self.cfg.mean_wind_walk_m2ps3)
        self._r = r
        self._t_last = t_last
        self._g = m.h
        self._held = None

    def start_segment(self, t_s: float, cos_psi: float, sin_psi: float, altitude_m: float,
                      rb_var: Array, sigma_w2: float, triangle_var: Array | None = None) -> None:  # fmt: skip
        """A segment whose first step is at boot time ``t_s``, heading ψ_s (its cos, sin),
        ``rb_var`` the prior variances of block 0's rigid-body states (in block order);
        ``triangle_var``: when starting from the prior, the filter's mean wind was seeded from
        the wind triangle with these error variances (N, E, D; else it starts at 0, σ₀)."""
        if not self.available:
            return
        cfg = self.cfg
        alt = self._alt = cfg.altitude_m if cfg.altitude_m is not None else altitude_m
        q_m = cfg.mean_wind_walk_m2ps3
        old = self._model
        r_new = _rot(cos_psi, sin_psi)
        if self._p_s is None or old is None:
            m = self._model = model_for(self.gain, cfg, alt)
            p = self._prior(m, sigma_w2, triangle_var, r_new)
        else:
            p = self.current()
            m = self._model = model_for(self.gain, cfg, alt)
            dt = self._pending_gap_s if self._t_last is None else t_s - m.period_s - self._t_last
            self._pending_gap_s = 0.0
            if dt > 0.5 * m.period_s:
                j, qd = m.gap(dt, sigma_w2, q_m)
                p = j @ p @ j.T + qd
            rel = r_new.T @ self._r  # old track frame → new (frames.start_segment)
            rot = np.eye(m.n_z)
            for i in range(0, len(m.idx_zeta), 3):
                ii = m.idx_zeta[i : i + 3]
                rot[np.ix_(ii, ii)] = rel
            dd = np.arange(m.n, m.n + 3)
            rot[np.ix_(dd, dd)] = rel
            p = rot @ p @ rot.T
        p = p.copy()
        p[m.idx_rb, :] = 0.0
        p[:, m.idx_rb] = 0.0
        p[m.idx_rb0, m.idx_rb0] = rb_var
        if self._fn is None or old is not m:
            self._fn = np.linalg.matrix_power(m.F, cfg.update_every_steps)
        self._start_from(0.5 * (p + p.T), r_new, sigma_w2, t_s - m.period_s, m.n_z)
        self._k = 0

    def _prior(self, m: ErrorModel, sigma_w2: float, triangle_var: Array | None, r: Array) -> Array:
        """The start, τ stationary. The filter's mean wind at 0, the wind N(0, σ₀² I): block 0's
        ζ error −(w̄ + d), Cov σ₀² I + Cov(d), Cov(·, τ) = −Cov(d, τ). Or at the wind triangle
        w̄ + g + e: its ζ error g − d + e = [−I, C_s] τ + e (e independent, ``triangle_var`` in
        NED, rotated into the track frame ``r``)."""
        pt = m.tau_stationary(sigma_w2, self.cfg.mean_wind_walk_m2ps3)
        nz = m.n_z
        p = np.zeros((nz, nz))
        tau = np.arange(m.n, nz)
        p[np.ix_(tau, tau)] = pt
        z0 = m.idx_zeta[:3]
        if triangle_var is None:
            p[np.ix_(z0, z0)] = self.cfg.prior_wind_sigma_mps**2 * np.eye(3) + pt[:3, :3]
            p[np.ix_(z0, tau)] = -pt[:3, :]
            p[np.ix_(tau, z0)] = -pt[:, :3]
            return p
        c = np.hstack([-np.eye(3), m.c_s])  # δw = g − d = [−I, C_s] τ
        p[np.ix_(z0, z0)] = c @ pt @ c.T + r.T @ np.diag(triangle_var) @ r
        p[np.ix_(z0, tau)] = c @ pt
        p[np.ix_(tau, z0)] = (c @ pt).T
        return p

    def step(self, t_s: float, sigma_w2: float) -> Array | None:
        """The step at boot time ``t_s``: Σ_k in NED (3×3, read-only; shared between the
        steps it is held for), or None when not available (no segment, or a gain too large)."""
        if self._p_s is None:
            return None
        self._k += 1
        self._t_last = t_s
        held = self._held
        if held is not None and (self._k - 1) % self.cfg.update_every_steps:
            return held
        m = self._model
        assert m is not None and self._d is not None and self._g is not None
        if self._k == 1:
            g = self._g = m.h @ m.F
        else:
            assert self._fn is not None
            g = self._g = self._g @ self._fn
        cfg = self.cfg
        k = self._k_diag
        hg, hn, hm = m.hph
        c = sigma_w2 * hg + hn + cfg.mean_wind_walk_m2ps3 * hm + (g @ self._d @ g.T) * k * k[:, None]
        fh = cfg.floor_h_mps**2 + cfg.floor_h_per_turb**2 * sigma_w2
        fv = cfg.floor_v_mps**2 + cfg.floor_v_per_turb**2 * sigma_w2
        c[0, 0] += fh
        c[1, 1] += fh
        c[2, 2] += fv
        r = self._r
        out = r @ c @ r.T
        out = 0.5 * (out + out.T)
        out.setflags(write=False)
        self._held = out
        a, b, d = out[0, 0], out[0, 1], out[1, 1]
        self.sigma_h_mps = math.sqrt(max(0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b), 0.0))
        return out
