"""The onboard filter step: the discrete gPC H∞ observer from a gain file.

State update (discretized Luenberger filter, Eq. (42), zero-order hold at ``meta.rate_hz``)::

    x⁺ = Φ x + Γ_u Δu + Γ_y Δy

Wind output, in the model's track frame (the caller rotates mean and covariance to NED):

* gPC coefficients of the mean wind  Z = Z_map x                      Eq. (41c)
  (coefficient-major: Z_j = Z[3j:3j+3], Eq. (36b))
* mean        E[w̄]   = Z_0                                            Eq. (30)–(31): E[φ_j] = 0, j ≥ 1
* covariance  Cov[w̄] = Σ_{j≥1} ⟨φ_j²⟩ Z_j Z_jᵀ                        Eq. (31c), orthogonality
* variance    Var[w̄_k] = Σ_{j≥1} ⟨φ_j²⟩ Z_{j,k}²                      (diagonal of the above)

A reduced gain (onboard.gain_file, schema 4: offline_synth/reduce.py) steps r states x_r with
the same equations (its Φ, Γ, Z_map are r-column) and shows the runtime the full gPC state
through its lift T and projection S (x ≈ T x_r, x_r = S x, S T = I): ``state`` is T x_r, and
``reset``, ``reset_rigid_body``, ``seed_states`` apply the full state's operation then project,
x_r ← S op(T x_r) (for the resets, r × r and r × |idx| maps made once). Its innovations predict
the measured states by C T x_r (the rows of T of block 0's measured states).

For a nominal gain (N_p = 1) the sum is empty: the covariance is exactly zero and the
estimate carries ``parametric=False`` ("no parameter variance available"), which is not the
same as "the parameters cause no variance".

numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from onboard.gain_file import N_WIND, GainFile, block_rigid_body_indices, measured_state_indices

#: steps per block of step_many's lifted recursion (a power of two: Φ^L by squaring)
_LIFT = 16
assert _LIFT & (_LIFT - 1) == 0


@dataclass(frozen=True)
class WindEstimate:
    """One filter output, in the model's track frame (x along track, z down).

    ``parametric`` is False for a nominal filter: its zero covariance means "not available".
    """

    wind_track_mps: NDArray[np.float64]
    cov_track_m2ps2: NDArray[np.float64]
    parametric: bool

    @property
    def var_track_m2ps2(self) -> NDArray[np.float64]:
        """Per-component variance (diagonal of the covariance), m²/s²."""
        return np.diag(self.cov_track_m2ps2).copy()


class WindFilter:
    """Steps the observer of one GainFile. Holds its own state; not thread-safe.

    Buffers are allocated once; ``step`` allocates only its result (a 3-vector and a 3×3).
    """

    def __init__(self, gain: GainFile) -> None:
        self.gain = gain
        n, n_u, n_y, n_p = gain.n_filter_states, gain.n_u, gain.n_y, gain.n_p
        self._n_u = n_u
        self._n_y = n_y
        self._n_p = n_p
        # One matvec per step: x⁺ = [Φ Γ_u Γ_y] [x; Δu; Δy]  (Eq. (42), discretized)
        self._m = np.ascontiguousarray(np.hstack([gain.Phi, gain.Gamma_u, gain.Gamma_y]))
        self._zmap = np.ascontiguousarray(gain.Z_map)
        self._norms_hi = np.ascontiguousarray(gain.norms[1:, None])  # ⟨φ_j²⟩, j ≥ 1
        self._rigid_idx = block_rigid_body_indices(gain.meta, n_p)
        self._lift, self._project = gain.lift, gain.project  # T, S of a reduced gain (else None)
        self._rb_map: NDArray[np.float64] | None = None
        if self._lift is not None and self._project is not None:  # x_r ← S P_ζ T x_r
            keep = np.setdiff1d(np.arange(gain.n_states), self._rigid_idx)
            self._rb_map = np.ascontiguousarray(self._project[:, keep] @ self._lift[keep, :])
        # Two [x; Δu; Δy] buffers: a step writes x⁺ into the other one's x (no copy back).
        self._bufs = (np.zeros(n + n_u + n_y), np.zeros(n + n_u + n_y))
        self._views = [(xv, xv[:n], xv[n : n + n_u], xv[n + n_u :], xv[n:], self._bufs[1 - k][:n])
                       for k, xv in enumerate(self._bufs)]  # [x; Δu; Δy], x, Δu, Δy, [Δu; Δy], x⁺
        self._use(0)
        self._z = np.zeros(N_WIND * n_p)
        self._z0 = self._z[:N_WIND]  # view: Z_0
        self._zh = self._z[N_WIND:].reshape(max(n_p - 1, 0), N_WIND)  # view: rows Z_jᵀ, j ≥ 1
        self._zhT = self._zh.T  # view
        self._zw = np.zeros((max(n_p - 1, 0), N_WIND))
        self._parametric = not gain.is_nominal
        self.n_steps = 0
        self._m_out = self._m
        self._lift_cache: tuple[NDArray[np.float64], ...] | None = None
        scale = np.repeat(np.concatenate([[1.0], np.sqrt(gain.norms[1:])]), N_WIND)
        self._zs = np.ascontiguousarray(self._zmap * scale[:, None])  # x -> [Z_0; √⟨φ_j²⟩ Z_j]
        self._R = np.eye(3)
        # The innovation of each step, ν = Δy − C x (x before the step; C picks block 0's
        # measured states: onboard.consistency), and step_many's outputs [Z; C x]
        self._sel = measured_state_indices(gain, lifted=True)
        self._c: NDArray[np.float64] | None = None  # a reduced gain's C T (n_y, r)
        self.innovation: NDArray[np.float64] | None = None  # the last step's (step, step_ned)
        self.innovations: NDArray[np.float64] | None = None  # step_many's (k, n_y)
        if self._sel is not None and self._lift is not None:
            self._c = np.ascontiguousarray(self._lift[self._sel])
            self._zs_ext = np.ascontiguousarray(np.vstack([self._zs, self._c]))
        elif self._sel is not None:
            self._zs_ext = np.ascontiguousarray(np.vstack([self._zs, np.eye(n)[self._sel]]))
        else:
            self._zs_ext = self._zs
        self.set_track_heading(1.0, 0.0)

    # -- state -----------------------------------------------------------------------------
    def _use(self, k: int) -> None:
        """Make buffer k the current [x; Δu; Δy], the other one's x the target of x⁺."""
        self._cur = k
        self._xv, self._x, self._du, self._dy, self._uy, self._x_next = self._views[k]

    def _predict(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """C x: the measured states the filter predicts from its state x (module docstring)."""
        assert self._sel is not None
        return x[self._sel] if self._c is None else self._c @ x

    @property
    def state(self) -> NDArray[np.float64]:
        """A copy of the current state x (a reduced gain's: its lift T x_r, gain.n_states)."""
        return self._x.copy() if self._lift is None else self._lift @ self._x

    def reset(self, x0: ArrayLike | None = None) -> None:
        """Set the state to ``x0`` (default zeros: the trim point; shape (gain.n_states,), a
        reduced gain projects it: x_r = S x0) and the step count to 0."""
        if x0 is None:
            self._x.fill(0.0)
        else:
            a = np.asarray(x0, dtype=np.float64)
            if a.shape != (self.gain.n_states,):
                raise ValueError(f"x0 must have shape {(self.gain.n_states,)}, got {a.shape}")
            self._x[:] = a if self._project is None else self._project @ a
        self.n_steps = 0

    def reset_rigid_body(self) -> None:
        """Zero the rigid-body perturbation states of every gPC block; keep the wind states ζ.

        Used at a new straight segment: the perturbations restart about the new nominal track
        while the low-pass wind states (Eq. (19)) carry over.
        """
        if self._rb_map is None:
            self._x[self._rigid_idx] = 0.0
        else:
            self._x[:] = self._rb_map @ self._x

    def seed_states(self, idx: NDArray[np.intp], values: list[float]) -> None:
        """Set the states ``idx`` to ``values`` (a segment's first sample: its measured
        rigid-body states, issue #14 item 1), the rest kept (a reduced gain: in its lift,
        x_r ← x_r + S[:, idx] (values − T[idx] x_r))."""
        if self._lift is None or self._project is None:
            self._x[idx] = values
        else:
            self._x += self._project[:, idx] @ (np.asarray(values) - self._lift[idx] @ self._x)

    # -- step -----------------------------------------------------------------------------
    def step(self, du: ArrayLike, dy: ArrayLike) -> WindEstimate:
        """Advance one sample with input and measurement perturbations about trim."""
        du_a = du if type(du) is np.ndarray else np.asarray(du)
        dy_a = dy if type(dy) is np.ndarray else np.asarray(dy)
        if du_a.shape != self._du.shape or dy_a.shape != self._dy.shape:
            raise ValueError(
                f"step needs du ({self._n_u},) and dy ({self._n_y},), got {du_a.shape} and {dy_a.shape}"
            )
        self._du[:] = du_a
        self._dy[:] = dy_a
        # NaN/inf anywhere in du or dy (sum of the entries as Python floats: not finite then)
        if not math.isfinite(sum(self._uy.tolist())):
            raise ValueError("filter input has non-finite entries (du or dy)")
        if self._sel is not None:
            self.innovation = self._dy - self._predict(self._x)
        np.matmul(self._m, self._xv, out=self._x_next)  # Φ x + Γ_u Δu + Γ_y Δy, Eq. (42)
        self._use(1 - self._cur)  # x⁺ is the state now
        self.n_steps += 1
        return self.estimate()

    # -- the estimator's step: x⁺ and the NED outputs from one product ---------------------
    @property
    def parametric(self) -> bool:
        """False for a nominal gain: its zero covariance means "not available"."""
        return self._parametric

    def set_track_heading(self, cos_psi: float, sin_psi: float) -> None:
        """Fold the track→NED rotation R = R_z(ψ_s) of the current segment into the output rows
        of :meth:`step_ned`: O = [M; S (I ⊗ R) Z_map M], with M = [Φ Γ_u Γ_y] and S scaling
        coefficient j ≥ 1 by √⟨φ_j²⟩, so that one matrix-vector product gives x⁺ and the
        rotated, scaled gPC coefficients of the mean wind."""
        n, n_p = self.gain.n_filter_states, self._n_p
        self._R = R = np.array([[cos_psi, -sin_psi, 0.0], [sin_psi, cos_psi, 0.0], [0.0, 0.0, 1.0]])
        rz = np.einsum("ik,pkn->pin", R, self._zmap.reshape(n_p, N_WIND, n))  # R Z_j, Eq. (41c)
        rz[1:] *= np.sqrt(self.gain.norms[1:])[:, None, None]
        self._z_out = np.ascontiguousarray(rz.reshape(N_WIND * n_p, n))  # x⁺ → [z_0; √⟨φ_j²⟩ R Z_j]
        self._m_out = np.ascontiguousarray(np.vstack([self._m, self._z_out @ self._m]))

    def step_ned(self, du: list[float], dy: list[float]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`step` for the estimator: lists of floats in, the new mean wind (3,) and its
        covariance (3, 3) out, already in NED (rotated by :meth:`set_track_heading`'s heading):

            [x⁺; z] = O [x; Δu; Δy]                          Eq. (42), (41c)
            E[w̄_NED] = R Z_0 = z_0                            Eq. (30)
            Cov[w̄_NED] = Σ_{j≥1} ⟨φ_j²⟩ (R Z_j)(R Z_j)ᵀ = Σ_j z_j z_jᵀ = R Cov[w̄] Rᵀ   Eq. (31c)

        Fresh arrays, the caller's to keep. Raises ValueError on a non-finite entry."""
        uy = du + dy
        if len(du) != self._n_u or len(dy) != self._n_y:
            raise ValueError(
                f"step needs du ({self._n_u},) and dy ({self._n_y},), got {len(du)} and {len(dy)}"
            )
        if not math.isfinite(sum(uy)) and not all(map(math.isfinite, uy)):
            raise ValueError("filter input has non-finite entries (du or dy)")
        self._uy[:] = uy
        if self._sel is not None:
            self.innovation = self._dy - self._predict(self._x)
        o = self._m_out @ self._xv
        n = self._x.shape[0]
        self._x_next[:] = o[:n]
        self._use(1 - self._cur)  # x⁺ is the state now
        self.n_steps += 1
        mean = o[n : n + N_WIND].copy()
        if self._n_p == 1:
            return mean, np.zeros((N_WIND, N_WIND))
        zs = o[n + N_WIND :].reshape(self._n_p - 1, N_WIND)  # rows √⟨φ_j²⟩ (R Z_j)ᵀ
        return mean, zs.T @ zs

    def step_many(self, uy: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`step_ned` for k steps at once: ``uy`` (k, n_u + n_y) holds [Δu; Δy] of each
        (finite, checked by the caller). The recursion, x_{i+1} = Φ x_i + G uy_i with
        G = [Γ_u Γ_y] (Eq. (42)), and its outputs z_{i+1} = O_z x_{i+1} ([R Z_0; √⟨φ_j²⟩ R Z_j],
        Eq. (41c)), are taken L = _LIFT steps per product (the lifted system)::

            x_{b+1} = Φ^L x_b + [Φ^{L-1} G ... Φ G  G] u_b
            z_{b,m} = O_z Φ^m x_b + Σ_{j<m} O_z Φ^{m-1-j} G uy_{b,j},   m = 1..L

        where z_{b,m} = O_z x after the m-th step of block b (its output, as step_ned's)

        with u_b the L inputs of block b stacked: one matrix-vector product per L steps, the
        outputs of every block in two matrix products; the last k mod L steps one by one. The
        outputs are taken in the track frame and rotated to NED (R z_j) at the end, so the
        lifted matrices do not depend on the heading.
        Returns the means (k, 3) and covariances (k, 3, 3) in NED, as step_ned does step by
        step (equal to rounding: tests/onboard/test_replay_columns.py). The outputs also carry
        C x after each step, so the innovations ν_i = Δy_i − C x_i of the k steps are
        ``self.innovations`` (k, n_y) (C x_0 from the state before the first)."""
        n = self._x.shape[0]
        k = uy.shape[0]
        lift = _LIFT
        nb = k // lift
        r_w = self._z_out.shape[0]
        r = self._zs_ext.shape[0]
        z = np.empty((k, r))  # [Z_0; √⟨φ_j²⟩ Z_j; C x] of each step, track frame (rotated below)
        x = self._x.copy()
        x_first = x
        if nb:
            p_l, c_l, o_p, o_t = self._lifted()
            u = uy[: nb * lift].reshape(nb, -1)
            forcing = u @ c_l.T
            starts = np.empty((nb, n))
            for b in range(nb):
                starts[b] = x
                x = p_l @ x
                x += forcing[b]
            z[: nb * lift] = (starts @ o_p.T + u @ o_t.T).reshape(nb * lift, r)
        if nb * lift < k:
            rest = uy[nb * lift :]
            forcing = rest @ self._m[:, n:].T
            phi = self._m[:, :n]
            xs = np.empty((rest.shape[0], n))
            for i in range(rest.shape[0]):
                x = np.matmul(phi, x, out=xs[i])
                x += forcing[i]
            z[nb * lift :] = xs @ self._zs_ext.T
        if self._sel is not None:
            pred = np.empty((k, r - r_w))
            pred[0] = self._predict(x_first)
            pred[1:] = z[:-1, r_w:]
            self.innovations = uy[:, self._n_u :] - pred
        z = z[:, :r_w]
        self._x_next[:] = x
        self._use(1 - self._cur)
        self.n_steps += k
        zr = z.reshape(k, self._n_p, N_WIND) @ self._R.T  # R Z_j of each step: NED
        means = zr[:, 0]
        if self._n_p == 1:
            return means, np.zeros((k, N_WIND, N_WIND))
        zs = zr[:, 1:]
        return means, np.einsum("tji,tjk->tik", zs, zs)

    def _lifted(self) -> tuple[NDArray[np.float64], ...]:
        """The lifted system's matrices (see step_many), with O_z in the track frame
        ([Z_0; √⟨φ_j²⟩ Z_j]: step_many rotates its outputs): Φ^L, [Φ^{L-1} G ... G],
        [O_z Φ; ...; O_z Φ^L] and the block lower-triangular Toeplitz matrix of the Markov
        parameters O_z Φ^i G; made at the first call."""
        if self._lift_cache is not None:
            return self._lift_cache
        n = self._x.shape[0]
        phi, g = self._m[:, :n], self._m[:, n:]
        lift, q, o = _LIFT, g.shape[1], self._zs_ext
        r = o.shape[0]
        pg = [g]  # Φ^i G, i = 0..L-1 (products with the thin factor, not the powers of Φ)
        for _ in range(lift - 1):
            pg.append(phi @ pg[-1])
        op = [o @ phi]  # O_z Φ^m, m = 1..L
        for _ in range(lift - 1):
            op.append(op[-1] @ phi)
        p_l = phi
        for _ in range(lift.bit_length() - 1):  # Φ^L by squaring (L a power of two)
            p_l = p_l @ p_l
        c_l = np.hstack(pg[::-1])
        o_p = np.vstack(op)
        markov = [o @ x for x in pg]  # O_z Φ^i G
        o_t = np.zeros((lift * r, lift * q))
        for m in range(1, lift + 1):
            for j in range(m):
                o_t[(m - 1) * r : m * r, j * q : (j + 1) * q] = markov[m - 1 - j]
        self._lift_cache = mats = (p_l, c_l, o_p, o_t)
        return mats

    def estimate(self) -> WindEstimate:
        """Wind mean and covariance of the current state (no state change)."""
        np.matmul(self._zmap, self._x, out=self._z)  # Z = Z_map x, Eq. (41c)
        mean = self._z0.copy()  # Z_0: E[w̄]
        if self._n_p == 1:
            cov = np.zeros((N_WIND, N_WIND))
        else:
            np.multiply(self._zh, self._norms_hi, out=self._zw)  # ⟨φ_j²⟩ Z_jᵀ (_zh: rows Z_jᵀ, j ≥ 1)
            cov = self._zhT @ self._zw  # Σ_{j≥1} ⟨φ_j²⟩ Z_j Z_jᵀ, Eq. (31c)
        mean.setflags(write=False)
        cov.setflags(write=False)
        est = _new(WindEstimate)  # WindEstimate(mean, cov, parametric) without its __init__
        est.__dict__.update(wind_track_mps=mean, cov_track_m2ps2=cov, parametric=self._parametric)
        return est


_new = object.__new__


class FilterPair:
    """The airspeed gain's filter and its no-airspeed (fallback) companion, run side by side
    (issue #17 item 10), and which one the rows report.

    Both filters share the state space (the same airframe, rate and augmented model; only the
    measurement set differs: n_y 10 and 9), so the airspeed filter, held while its airspeed is
    bad, is re-seeded with the no-airspeed filter's state (:meth:`reseed`) when it comes back.
    A step's row comes from the filter :meth:`select` is asked for (``want``: 0 airspeed, 1 no
    airspeed); at a switch the two estimates' difference (|Δw|, 3-D) is the jump; above
    ``jump_mps`` the rows move from the old estimate to the new one linearly over
    ``blend_steps`` steps, each a convex combination of the two (mean and covariance), so
    that no row jumps by more than jump / (blend_steps + 1) plus the filters' own change."""

    def __init__(self, va: WindFilter, na: WindFilter, blend_steps: int, jump_mps: float = 0.3) -> None:
        self.va, self.na = va, na
        self.n_y_na = na.gain.n_y
        self.n_uy_na = na.gain.n_u + na.gain.n_y
        self.blend_steps = max(1, blend_steps)
        self.jump_mps = jump_mps
        self.source: int | None = None  # the filter the rows report (None: no step yet)
        self.blend_left = 0
        self.last_va: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self.last_na: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self.na_steps = 0  # steps of the no-airspeed filter since it started
        self.steps = [0, 0, 0]  # rows from the airspeed filter, the no-airspeed filter, a blend
        self.switches = 0
        self.jumps: list[float] = []  # |Δw| at each switch (m/s)

    def restart(self) -> None:
        """An autopilot reboot: no blend in progress (the last estimates and the counts of
        steps and switches go on)."""
        self.blend_left = 0

    def reseed(self) -> None:
        """The airspeed filter takes the no-airspeed filter's state (its airspeed is back)."""
        self.va.reset(self.na.state)
        self.last_va = None

    def select(
        self, want: int, mv: NDArray[np.float64] | None, cv: NDArray[np.float64] | None,
        mn: NDArray[np.float64], cn: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:  # fmt: skip
        """The row's mean and covariance at a step, and what it is (0, 1, 2: blend): ``mv, cv``
        the airspeed filter's (None: not stepped, its last output holds), ``mn, cn`` the
        no-airspeed filter's. The arrays returned are the caller's (fresh or given)."""
        if mv is None:
            last = self.last_va
        else:
            last = self.last_va = (mv, cv)  # type: ignore[assignment]
        self.last_na = (mn, cn)
        src = self.source
        if src is None or (want == 0 and last is None):
            src = self.source = want if last is not None else 1
        elif want != src:
            old, new = (last, (mn, cn)) if src == 0 else ((mn, cn), last)
            assert old is not None and new is not None
            jump = float(np.linalg.norm(new[0] - old[0]))
            self.jumps.append(jump)
            self.switches += 1
            self.source = src = want
            self.blend_left = self.blend_steps if jump > self.jump_mps else 0
        if self.blend_left and last is not None:
            n = self.blend_steps
            w = (n + 1 - self.blend_left) / (n + 1)  # weight of the new source
            self.blend_left -= 1
            a, b = (mn, cn) if src == 0 else last  # old
            c, d = last if src == 0 else (mn, cn)  # new
            self.steps[2] += 1
            return (1.0 - w) * a + w * c, (1.0 - w) * b + w * d, 2
        self.steps[src] += 1
        if src == 0:
            assert last is not None
            return last[0], last[1], 0
        return mn, cn, 1

    def step_ned(
        self, du: list[float], dy: list[float], va_step: bool, want: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
        """Both filters' step (the airspeed one when ``va_step``), and :meth:`select`."""
        mv = cv = None
        if va_step:
            mv, cv = self.va.step_ned(du, dy)
        mn, cn = self.na.step_ned(du, dy[: self.n_y_na])
        self.na_steps += 1
        return self.select(want, mv, cv, mn, cn)

    def step_many(
        self, uy: NDArray[np.float64], va_step: list[bool], want: list[int],
        na: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], list[int]]:  # fmt: skip
        """:meth:`step_ned` of k steps at once (WindFilter.step_many of each filter, the
        airspeed one on its steps only): means (k, 3), covariances (k, 3, 3), and each row's
        source. ``na``: the no-airspeed filter's outputs of these k steps, already stepped."""
        k = uy.shape[0]
        if na is None:
            mn, cn = self.na.step_many(np.ascontiguousarray(uy[:, : self.n_uy_na]))
            self.na_steps += k
        else:
            mn, cn = na
        if all(va_step):
            mv, cv = self.va.step_many(uy)
            if self.source == 0 and not self.blend_left and all(w == 0 for w in want):
                self.steps[0] += k
                self.last_va, self.last_na = (mv[-1], cv[-1]), (mn[-1], cn[-1])
                return mv, cv, [0] * k
            idx = list(range(k))
        else:
            idx = [i for i, s in enumerate(va_step) if s]
            mv, cv = self.va.step_many(uy[idx]) if idx else (np.empty((0, 3)), np.empty((0, 3, 3)))
        means, covs = np.empty((k, 3)), np.empty((k, 3, 3))
        srcs = []
        j = 0
        for i in range(k):
            a = b = None
            if j < len(idx) and idx[j] == i:
                a, b = mv[j], cv[j]
                j += 1
            m, c, s = self.select(want[i], a, b, mn[i], cn[i])
            means[i], covs[i] = m, c
            srcs.append(s)
        return means, covs, srcs

    def summary(self, period_s: float) -> dict[str, object]:
        return {
            "time_on_airspeed_gain_s": self.steps[0] * period_s,
            "time_on_fallback_gain_s": self.steps[1] * period_s,
            "time_blending_s": self.steps[2] * period_s,
            "switches": self.switches,
            "max_switch_jump_mps": max(self.jumps) if self.jumps else None,
        }


def simulate(
    gain: GainFile,
    du_seq: ArrayLike,
    dy_seq: ArrayLike,
    x0: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Offline simulation of the same observer: states x_1..x_T after each of T steps.

    ``du_seq`` is (T, n_u), ``dy_seq`` (T, n_y); returns (T, n). The input terms are
    computed for all steps at once, then x_{k+1} = Φ x_k + (Γ_u Δu_k + Γ_y Δy_k).
    """
    du = np.asarray(du_seq, dtype=np.float64)
    dy = np.asarray(dy_seq, dtype=np.float64)
    if du.ndim != 2 or du.shape[1] != gain.n_u:
        raise ValueError(f"du_seq must be (T, {gain.n_u}), got {du.shape}")
    if dy.shape != (du.shape[0], gain.n_y):
        raise ValueError(f"dy_seq must be ({du.shape[0]}, {gain.n_y}), got {dy.shape}")
    forcing = du @ gain.Gamma_u.T + dy @ gain.Gamma_y.T  # (T, n)
    n = gain.n_filter_states  # (a reduced gain: its own r states)
    x = np.zeros(n) if x0 is None else np.array(x0, dtype=np.float64)
    out = np.empty((du.shape[0], n))
    for k in range(du.shape[0]):
        x = gain.Phi @ x + forcing[k]
        out[k] = x
    return out


def wind_from_states(
    gain: GainFile, states: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Vectorized wind mean (T, 3) and covariance (T, 3, 3) of states (T, n).

    Same formulas as :meth:`WindFilter.estimate` (Eq. (41c), (31c)).
    """
    x = np.atleast_2d(np.asarray(states, dtype=np.float64))
    z = (x @ gain.Z_map.T).reshape(x.shape[0], gain.n_p, N_WIND)
    mean = z[:, 0, :].copy()
    zh = z[:, 1:, :]
    cov = np.einsum("tji,j,tjk->tik", zh, gain.norms[1:], zh)
    return mean, cov
