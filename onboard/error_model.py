"""The linear error system of the fixed-gain filter that actually runs (issue #14 item 1).

The runtime's filter (onboard.filter, Eq. (42) discretized by zero-order hold) has a fixed gain,
so its estimation error obeys linear dynamics, driven by the turbulence, the sensor noise and
the mean wind's own slow variation. This module builds that system from a gain file's own
pieces and the runtime's noise and turbulence models, numpy only; onboard.error_cov propagates
its covariance on the runtime's clock. The derivation (docs/design/total-error-covariance.md):

Truth, nominal θ (ξ = 0), in the augmented state x_A = [x; ζ] of Eq. (20), with the wind
w = w̄ + g split into its mean w̄ and the gust g = C_s s, and the terms the paper drops::

    ẋ_A = A_A x_A + B_A u + Π_A δw − E_v R_BI(θ₀) ġ,   δw = w − ζ       Eq. (4), (13), (19b)
    ṡ = A_s s + B_s η (Dryden, unit-intensity shaping),  dw̄/dt = η_m     (MIL-HDBK-1797)
    ζ̇ = ω_c (w − ζ)                                                     Eq. (18)–(19)

Error coordinates: E = X − P₀ x_A (P₀ embeds the truth in gPC block 0; the higher blocks'
truth is 0), d = ζ − w̄, τ = [d; s]. With y_k = C x_A(t_k) + v_k, v_k ~ N(0, R)::

    τ̇ = A_τ τ + B_g η + B_m η_m,   A_τ = [[−ω_c I, ω_c C_s], [0, A_s]], B_g = [0; B_s], B_m = [−I; 0]
    E_{k+1} = Φ E_k + M₁ τ_k + M₂ τ_{k+1} + Γ_y v_k
    M₁,₂ = −(T/2) P₀Π_A [−I, C_s] ∓ P₀E_v R_BI [0, C_s]     (trapezoid for δw, exact increment for g)

The residuals [Φ P₀ + Γ_y C − P₀ e^{A_A T}] x_k and (Γ_u − P₀Γ_A) u_k vanish on the position and
ζ columns (so a constant wind and the position drift cancel); the O(T) remainder on the other
columns is dropped and belongs to the empirical model-error floor (onboard.error_cov). The joint
discrete system z = [E; τ]::

    z_{k+1} = F z_k + w_k,   F = [[Φ, M₁ + M₂ Φ_τ], [0, Φ_τ]]
    Q = [M₂; I] (σ_w² Q_τg + q_m Q_τm) [M₂; I]ᵀ + diag(Γ_y R Γ_yᵀ, 0)     (Φ_τ, Q_τ by Van Loan over T)
    wind error e_k = H z_k,  H = [Z_map[0:3], 0]                            Eq. (41c), (30)

A reduced gain (onboard.gain_file schema 4) is the filter X̂ = T x_r of its lift: exactly
X̂⁺ = (T Φ_r S) X̂ + T Γ_u,r u + T Γ_y,r y while X̂ stays in the range of T (S T = I), so its error
system is the one above with Φ → T Φ_r S, Γ_y → T Γ_y,r and H block 0's ζ rows (the full gain's
Z_map, the ζ selector: offline_synth/reduce.py refuses any other), in the full coordinates, at
the full cost. The residual [T Φ_r S P₀ + T Γ_y,r C − P₀ e^{A_A T}] no longer vanishes on the
position and ζ columns: it is the reduction error acting on the truth, which this model drops
(it is bounded by the reduction's bound, the gain's ``reduced`` metadata). A reduced gain of a
filter over ``max_states`` (onboard.error_cov) gets no error model, as its full gain does not.

P∞ = F P∞ Fᵀ + Q is linear in the intensities: P∞ = σ_w² P_g + P_n + q_m P_m (three discrete
Lyapunov solves by doubling, at the first segment).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from onboard.gain_file import N_WIND, GainFile, block_rigid_body_indices, measured_state_indices

FT_PER_M = 1.0 / 0.3048
KT_TO_MPS = 0.514444
N_TAU = 8  # τ = [d (3); s (5)]: d = ζ − w̄, s the Dryden shaping states (u: 1, v: 2, w: 2)

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SensorNoiseModel:
    """1-σ white noise of each measurement the filter takes (the R of the error system).

    Defaults: typical of a PX4 EKF2 solution and its sensors at the estimator's rate, and the
    same numbers as the project's simulator (sitl/sensors.py SensorNoise, held equal by
    tests/onboard/test_error_model.py): position 0.02 m (the EKF's position output between
    GNSS fixes, u-blox M8/M9 with RTK-free fusion smooths to cm level over 20 ms), attitude
    1 mrad (EKF2 attitude output noise), body rates 3 mrad/s (ICM-20602/ICM-42688 gyro noise
    density ≈ 0.004 °/s/√Hz over a 50 Hz bandwidth ≈ 0.5 mrad/s, plus vibration), airspeed
    0.2 m/s (MS4525DO differential pressure noise at 20 m/s)."""

    position_m: float = 0.02
    attitude_rad: float = 1e-3
    rate_radps: float = 3e-3
    airspeed_mps: float = 0.2

    def variances(self, n_y: int) -> Array:
        """R's diagonal for the first n_y measurements [X (3), Θ (3), ω (3), V_a]."""
        v = [self.position_m**2] * 3 + [self.attitude_rad**2] * 3 + [self.rate_radps**2] * 3
        v.append(self.airspeed_mps**2)
        if n_y > len(v):
            raise ValueError(f"the error model knows 10 measurements, the gain has {n_y}")
        return np.array(v[:n_y])


@dataclass(frozen=True)
class DrydenLengths:
    """MIL-HDBK-1797 (MIL-F-8785C) low-altitude Dryden scale lengths (m) at ``altitude_m``
    above ground, and σ_u / σ_w (= σ_v / σ_w): h in ft, clamped to 10–1000 ft,
    L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2, σ_u / σ_w = (0.177 + 0.000823 h)^−0.4."""

    L_u_m: float
    L_w_m: float
    ratio_uw: float

    @classmethod
    def at(cls, altitude_m: float) -> DrydenLengths:
        h = min(max(altitude_m * FT_PER_M, 10.0), 1000.0)
        k = 0.177 + 0.000823 * h
        return cls(L_u_m=h / k**1.2 / FT_PER_M, L_w_m=h / FT_PER_M, ratio_uw=k**-0.4)


def expm(a: Array) -> Array:
    """Matrix exponential of a small matrix: [6/6] Padé with scaling and squaring
    (Higham, SIAM J. Matrix Anal. Appl. 26 (2005)), ‖A/2^s‖₁ ≤ 0.5: truncation ≤ 1e-16."""
    norm = float(np.abs(a).sum(axis=0).max()) if a.size else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    x = a / (2.0**s)
    c = [1.0, 1 / 2, 5 / 44, 1 / 66, 1 / 792, 1 / 15840, 1 / 665280]  # [6/6] Padé coefficients
    ident = np.eye(a.shape[0])
    num = c[0] * ident
    den = c[0] * ident
    p = ident
    for k in range(1, 7):
        p = p @ x
        num = num + c[k] * p
        den = den + (-1) ** k * c[k] * p
    e = np.linalg.solve(den, num)
    for _ in range(s):
        e = e @ e
    return np.asarray(e, dtype=np.float64)


def van_loan(a: Array, b: Array, t: float) -> tuple[Array, Array]:
    """Φ = e^{A t} and Q_d = ∫₀ᵗ e^{Aτ} B Bᵀ e^{Aᵀτ} dτ (Van Loan, IEEE TAC 23 (1978)) for white
    noise of unit intensity through B."""
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a * t
    m[:n, n:] = b @ b.T * t
    m[n:, n:] = a.T * t
    e = expm(m)
    phi = e[n:, n:].T
    q = phi @ e[:n, n:]
    return phi, 0.5 * (q + q.T)


def lyap_continuous(a: Array, q: Array) -> Array:
    """P with A P + P Aᵀ + Q = 0 (Kronecker form; small A only)."""
    n = a.shape[0]
    ident = np.eye(n)
    k = np.kron(ident, a) + np.kron(a, ident)
    p = np.linalg.solve(k, -q.reshape(-1)).reshape(n, n)
    return 0.5 * (p + p.T)


def lyap_discrete(
    f: Array, qs: list[Array], tol: float = 1e-13, keep_above: float = 1e-10
) -> tuple[list[Array], list[NDArray[np.float32]]]:
    """P_i = Σ_k F^k Q_i F^kᵀ for each Q_i, by doubling (Smith's method: P ← P + A P Aᵀ,
    A ← A², A = F^(2^j)); also returns the powers F^(2^j), j ≥ 1, in float32, while their
    largest entry is above ``keep_above`` (onboard.error_cov forms F^k from them; beyond, the
    transient F^k D F^kᵀ is below 1e-20 of D: zero). F must be Schur stable (a synthesized
    filter is: its gain file says so)."""
    a = f.copy()
    ps = [q.copy() for q in qs]
    powers: list[NDArray[np.float32]] = []
    for _ in range(40):
        for i, p in enumerate(ps):
            ps[i] = p + a @ p @ a.T
        a = a @ a
        big = float(np.abs(a).max())
        if big > keep_above:
            powers.append(a.astype(np.float32))
        if big < tol:
            break
    else:
        raise ValueError("the filter's error dynamics are not stable (doubling did not converge)")
    return [0.5 * (p + p.T) for p in ps], powers


def gust_shaping(v_mps: float, lengths: DrydenLengths) -> tuple[Array, Array, Array]:
    """Dryden shaping in time (frozen field at airspeed V, a = V/L), unit intensity of the
    vertical gust: u first order, ṡ = −a s + √(2a) η; v and w (1 + √3 τs)/(1 + τs)², τ = 1/a;
    C_s scaled so the stationary output variances are (σ_u/σ_w)², (σ_v/σ_w)², 1.
    Returns A_s (5×5), B_s (5×3), C_s (3×5)."""
    a_s = np.zeros((5, 5))
    b_s = np.zeros((5, 3))
    c_s = np.zeros((3, 5))
    a = v_mps / lengths.L_u_m
    a_s[0, 0] = -a
    b_s[0, 0] = math.sqrt(2 * a)
    c_s[0, 0] = 1.0
    for axis, length, i in ((1, lengths.L_u_m, 1), (2, lengths.L_w_m, 3)):
        a = v_mps / length
        blk = np.array([[-a, 0.0], [1.0, -a]])
        a_s[i : i + 2, i : i + 2] = blk
        b_s[i, axis] = 1.0
        c = np.array([math.sqrt(3.0), a * (1 - math.sqrt(3.0))])
        p = lyap_continuous(blk, np.outer(b_s[i : i + 2, axis], b_s[i : i + 2, axis]))
        c_s[axis, i : i + 2] = c / math.sqrt(float(c @ p @ c))
    c_s = np.diag([lengths.ratio_uw, lengths.ratio_uw, 1.0]) @ c_s
    return a_s, b_s, c_s


@dataclass(frozen=True)
class ErrorModel:
    """The joint error system of one gain at one altitude (see the module docstring).

    P∞ = sigma_w² P_g + P_n + q_m P_m; ``powers`` are F^(2^j); ``h`` the wind-error rows."""

    n: int  # filter states
    period_s: float
    F: Array
    P_g: NDArray[np.float32]  # steady covariance per unit σ_w² (m²/s²); float32: memory
    P_n: NDArray[np.float32]  # steady covariance from sensor noise
    P_m: NDArray[np.float32]  # steady covariance per unit q_m (m²/s³)
    h: Array  # 3 × n_z
    powers: tuple[NDArray[np.float32], ...]  # F^(2^j), j = 1, 2, …
    a_tau: Array
    b_g: Array
    b_m: Array
    c_s: Array
    omega_c: float
    idx_zeta: NDArray[np.intp]  # ζ states of every block (rotated at a segment start)
    idx_rb: NDArray[np.intp]  # rigid-body states of every block (reset at a segment start)
    idx_rb0: NDArray[np.intp]  # block 0's rigid-body states, in block order
    hph: tuple[Array, Array, Array]  # H P_g Hᵀ, H P_n Hᵀ, H P_m Hᵀ (3×3 each)
    innovation: InnovationModel | None = None  # the innovations' covariances (issue #18)

    @property
    def n_z(self) -> int:
        return self.n + N_TAU

    def steady(self, sigma_w2: float, q_m: float) -> Array:
        """P∞ (float64)."""
        p = sigma_w2 * self.P_g.astype(np.float64)
        p += self.P_n
        p += q_m * self.P_m.astype(np.float64)
        return p

    def power(self, k: int) -> Array:
        """F^k from F and the binary powers (zero beyond them: see lyap_discrete)."""
        out = self.F.copy() if k & 1 else np.eye(self.n_z)
        k >>= 1
        j = 0
        while k:
            if k & 1:
                if j >= len(self.powers):
                    return np.zeros((self.n_z, self.n_z))
                out = self.powers[j].astype(np.float64) @ out
            k >>= 1
            j += 1
        return out

    def tau_stationary(self, sigma_w2: float, q_m: float) -> Array:
        """Covariance of τ at stationarity (continuous Lyapunov; d's random-walk forcing is
        balanced by its −ω_c decay)."""
        q = self.b_g @ self.b_g.T * sigma_w2 + self.b_m @ self.b_m.T * q_m
        return lyap_continuous(self.a_tau, q)

    def gap(self, dt_s: float, sigma_w2: float, q_m: float) -> tuple[Array, Array]:
        """The filter frozen for dt: τ evolves, and block 0's ζ error loses the truth's ζ
        change c = ∫ ω_c (g − d) dt. The map z → J z + W ω of that interval: (J, W Q Wᵀ)."""
        nt = N_TAU
        a = np.zeros((nt + 3, nt + 3))
        a[:nt, :nt] = self.a_tau
        a[nt:, :3] = -self.omega_c * np.eye(3)
        a[nt:, 3:nt] = self.omega_c * self.c_s
        b = np.zeros((nt + 3, 6))
        b[:nt, :3] = self.b_g * math.sqrt(sigma_w2)
        b[:nt, 3:] = self.b_m * math.sqrt(q_m)
        ph, qd = van_loan(a, b, max(dt_s, 1e-6))
        nz = self.n_z
        j = np.eye(nz)
        w = np.zeros((nz, nt + 3))
        z0 = self.idx_zeta[:3]
        j[self.n :, self.n :] = ph[:nt, :nt]
        w[self.n :, :nt] = np.eye(nt)
        j[np.ix_(z0, np.arange(self.n, nz))] -= ph[nt:, :nt]
        w[z0, nt:] = -np.eye(3)
        return j, w @ qd @ w.T


def _filter_maps(gain: GainFile) -> tuple[Array, Array, Array]:
    """Φ, Γ_y and block 0's wind rows of the filter in the full gPC state (module docstring: a
    reduced gain's lifted T Φ_r S, T Γ_y,r and the ζ selector)."""
    if gain.lift is None or gain.project is None:
        return np.asarray(gain.Phi), np.asarray(gain.Gamma_y), np.asarray(gain.Z_map[:N_WIND])
    t, s = gain.lift, gain.project
    h = np.zeros((N_WIND, gain.n_states))
    h[:, list(gain.meta.wind_state_indices)] = np.eye(N_WIND)
    return t @ (gain.Phi @ s), t @ gain.Gamma_y, h


def build_error_model(
    gain: GainFile,
    noise: SensorNoiseModel,
    altitude_m: float,
    lowpass_hz: float,
    system: list[Array] | None = None,
) -> ErrorModel:
    """The error system of ``gain`` (module docstring) at ``altitude_m`` above ground. If
    ``system`` is a list, F, Q_g, Q_n and Q_m are appended to it (for a test)."""
    meta = gain.meta
    t = 1.0 / meta.rate_hz
    n, bs, n_p = gain.n_states, meta.block_size, gain.n_p
    wi = list(meta.wind_state_indices)
    names = list(meta.state_names)
    phi, gy, h_wind = _filter_maps(gain)
    need = ("X_N", "X_E", "X_D", "theta", "u_r", "v_r", "w_r")
    if any(s not in names[:bs] for s in need) or len(wi) != N_WIND:
        raise ValueError("the error model needs the fixed-wing state layout (X, Θ, v_r, ω, ζ)")
    i_pos, i_vel = names.index("X_N"), names.index("u_r")
    v = float(meta.trim_airspeed_mps)
    theta0 = float(gain.x_trim[names.index("theta")])
    wc = 2.0 * math.pi * lowpass_hz
    lengths = DrydenLengths.at(altitude_m)
    a_s, b_s, c_s = gust_shaping(v, lengths)
    a_tau = np.block([[-wc * np.eye(3), wc * c_s], [np.zeros((5, 3)), a_s]])
    b_g = np.vstack([np.zeros((3, 3)), b_s])
    b_m = np.vstack([-np.eye(3), np.zeros((5, 3))])
    phi_t, q_tg = van_loan(a_tau, b_g, t)
    _, q_tm = van_loan(a_tau, b_m, t)
    p0_pi = np.zeros((n, 3))  # P₀Π_A: δw drives the position (Eq. (13a)) and ζ (Eq. (19b))
    p0_pi[i_pos : i_pos + 3] = np.eye(3)
    p0_pi[wi] = wc * np.eye(3)
    c, s = math.cos(theta0), math.sin(theta0)
    r_bi = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # body from track, pitch θ₀
    p0_ev = np.zeros((n, 3))
    p0_ev[i_vel : i_vel + 3] = r_bi
    c_dw = np.hstack([-np.eye(3), c_s])  # δw = g − d
    c_g = np.hstack([np.zeros((3, 3)), c_s])
    m1 = -0.5 * t * p0_pi @ c_dw - p0_ev @ c_g
    m2 = -0.5 * t * p0_pi @ c_dw + p0_ev @ c_g
    nz = n + N_TAU
    f = np.zeros((nz, nz))
    f[:n, :n] = phi
    f[:n, n:] = m1 + m2 @ phi_t
    f[n:, n:] = phi_t
    g = np.vstack([m2, np.eye(N_TAU)])
    q_g = g @ q_tg @ g.T
    q_m = g @ q_tm @ g.T
    q_n = np.zeros((nz, nz))
    q_n[:n, :n] = (gy * noise.variances(gain.n_y)) @ gy.T
    if system is not None:
        system += [f, q_g, q_n, q_m]
    (p_g, p_n, p_m), powers = lyap_discrete(f, [q_g, q_n, q_m])
    h = np.zeros((3, nz))
    h[:, :n] = h_wind
    idx_zeta = np.array([j * bs + i for j in range(n_p) for i in wi], dtype=np.intp)
    idx_rb = block_rigid_body_indices(meta, n_p)
    hph = (h @ p_g @ h.T, h @ p_n @ h.T, h @ p_m @ h.T)
    innov = innovation_model(gain, f, gy, noise.variances(gain.n_y), (p_g, p_n, p_m))
    f32 = np.float32
    return ErrorModel(
        n=n, period_s=t, F=f, P_g=p_g.astype(f32), P_n=p_n.astype(f32), P_m=p_m.astype(f32), h=h,
        powers=tuple(powers), a_tau=a_tau,
        b_g=b_g, b_m=b_m, c_s=c_s, omega_c=wc, idx_zeta=idx_zeta, idx_rb=idx_rb,
        idx_rb0=idx_rb[: bs - len(wi)], hph=hph, innovation=innov,
    )  # fmt: skip


@dataclass(frozen=True)
class InnovationModel:
    """The innovations of the filter that runs, ν_k = Δy_k − C X̂_k (the measurement less the
    filter's prediction of it from its state before the step; C picks block 0's measured states,
    V_a its u_r: offline_synth.augment.measurement_matrix), in the error coordinates of the module
    docstring: ν_k = −C E_k + v_k. With P the stationary covariance of z = [E; τ] (linear in
    the intensities: σ_w² P_g + P_n + q_m P_m)::

        S = Cov(ν_k) = C P_EE Cᵀ + R                                  (E_k is independent of v_k)
        Λ = Cov(ν_{k+1}, ν_k) = C (F P)_EE Cᵀ − C Γ_y R               (v_k enters E_{k+1} by Γ_y)

    each stored as its three parts (g: per unit σ_w², n: sensor noise with R, m: per unit q_m)."""

    sel: NDArray[np.intp]  # the state of X̂ each measurement predicts (block 0)
    S: tuple[Array, Array, Array]  # S_g, S_n (R included), S_m: n_y × n_y each
    lag1: tuple[Array, Array, Array]  # Λ_g, Λ_n (−C Γ_y R included), Λ_m

    def covariance(self, sigma_w2: float, q_m: float) -> Array:
        """S at these intensities."""
        g, n, m = self.S
        return sigma_w2 * g + n + q_m * m

    def lag1_covariance(self, sigma_w2: float, q_m: float) -> Array:
        """Λ at these intensities."""
        g, n, m = self.lag1
        return sigma_w2 * g + n + q_m * m


def innovation_model(
    gain: GainFile, f: Array, gamma_y: Array, r_diag: Array, ps: tuple[Array, Array, Array]
) -> InnovationModel | None:
    """The InnovationModel of ``gain`` from its joint error system (F, Γ_y, R and the three
    stationary parts of P); None when a measurement is not one of the model's states."""
    sel = measured_state_indices(gain, lifted=True)  # (a reduced gain: in its lift, C T x_r)
    if sel is None:
        return None
    r = np.diag(r_diag)
    s_parts = []
    l_parts = []
    for i, p in enumerate(ps):
        pe = p[np.ix_(sel, sel)]
        fp = f[sel, :] @ p[:, sel]
        s_parts.append(pe + (r if i == 1 else 0.0))
        l_parts.append(fp - (gamma_y[sel, :] @ r if i == 1 else 0.0))
    sym = [0.5 * (s + s.T) for s in s_parts]
    return InnovationModel(sel=sel, S=(sym[0], sym[1], sym[2]), lag1=(l_parts[0], l_parts[1], l_parts[2]))


def lowpass_cutoff_hz(gain: GainFile, default_hz: float = 0.05) -> float:
    """The gain's mean-wind low-pass cutoff (its synthesis config, Eq. (19)); ``default_hz``
    (offline_synth's default) for a gain that does not record it."""
    cfg = gain.extra.get("synth_config") if isinstance(gain.extra, dict) else None
    aug = cfg.get("augment") if isinstance(cfg, dict) else None
    hz = aug.get("lowpass_cutoff_hz") if isinstance(aug, dict) else None
    if isinstance(hz, (int, float)) and not isinstance(hz, bool) and math.isfinite(hz) and hz > 0:
        return float(hz)
    return default_hz
