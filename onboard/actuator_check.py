"""Is the actuator map the aircraft's? Paired tests of the running filter against its rivals (issue #18).

The innovations' NIS (onboard.consistency) sees a wrong aircraft, but a wrong actuator sign or
channel order can hide from it: the filter's wind states absorb the slow part of the wrong input
effect, and the turbulence-driven innovations are far larger than what is left (a reversed
elevator raised the rates' NIS of a moderate-turbulence sitl flight by 1 %). So each plausible
wiring mistake is tested against the map in use directly, as a generalized likelihood-ratio test
between two filters that see the same data (Willsky & Jones, IEEE TAC 21 (1976); Basseville &
Nikiforov, *Detection of Abrupt Changes*, 1993, ch. 7): hypothesis h maps the inputs by M_h
(a sign reversed, two channels swapped) instead of I. Its filter differs from the running one by
δ_h, which is linear in the inputs alone (Eq. (42) with Γ_u M_h for Γ_u)::

    δ_h⁺ = Φ₀ δ_h + Γ_u0 (M_h − I) Δu,    ν_h = ν − C δ_h                (δ_h = 0 at a segment start)

with Φ₀, Γ_u0 block 0's part of the filter (the gPC blocks' coupling left out: the rival is the
nominal filter's; exact for a nominal gain), so a rival costs a 15-state step. With W = S⁻¹ of
the judged groups (block diagonal; the innovations' covariance, onboard.error_model), the
difference of the two NIS at a step and its expectation's scale::

    D_h = νᵀ W ν − ν_hᵀ W ν_h = 2 νᵀ W C δ_h − (C δ_h)ᵀ W (C δ_h),     E_h = (C δ_h)ᵀ W (C δ_h)

If the map in use is right, ν is the filter's own innovation and the window's mean D̄_h ≈ −Ē_h
(plus twice the closed loop's correlation of ν with C δ_h); if h is the truth, ν = ν_h + C δ_h
and D̄_h ≈ +Ē_h. So the normalised z_h = ΣD_h / ΣE_h over the window is near −1 for a right map
and near +1 for a wrong one (0: the two fit equally well). A window decides h only when the
rival's predictions differ from the running filter's by at least ``actuator_min_energy`` (Ē_h, in units
of the innovations' own covariance: 1 = one standard deviation): a channel that does not move
(the rudder in still air) cannot be tested, and then a wrong map does not matter to the
estimate either. A wrong map is reported when z_h > ``actuator_z_bound`` in a decided window
(onboard.consistency.ConsistencyConfig, whose ``actuator_min_energy`` is the energy above).

The sequential form (onboard.consistency): ½ D_h is the per-step log-likelihood ratio of
rival h against the map in use for Gaussian innovations with covariance S, so Page's CUSUM of
it (Page, Biometrika 41 (1954); Basseville & Nikiforov 1993, §2.2) accumulates the evidence
over all checked time instead of fixed windows, per measurement group b (a wrong elevator shows
on the airspeed, where the wind states absorb it least, long before the rates)::

    G_{h,b,k} = max(0, G_{h,b,k−1} + D_{h,b,k})                    (G = 0 at the first step)

whose drift is −E under the map in use and +E under the rival: time to trip ≈ bound / Ē.
The innovations are correlated from step to step, so the bound is not the white-noise one but
fitted on matched flights (bench/consistency_fit.py). :meth:`ActuatorCheck.run` gives D and E
per group for both.

numpy only.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from onboard.gain_file import GainFile

Array = NDArray[np.float64]

#: The rivals: (name, the input map M on u = [δT, δa, δe, δr]).
_SIGNS = (("aileron sign reversed", 1), ("elevator sign reversed", 2), ("rudder sign reversed", 3))
_SWAPS = (("aileron and rudder swapped", 1, 3), ("aileron and elevator swapped", 1, 2),
          ("elevator and rudder swapped", 2, 3))  # fmt: skip


def hypotheses() -> list[tuple[str, Array]]:
    """The wiring mistakes tested, each with its input map M (4 × 4)."""
    out = []
    for name, j in _SIGNS:
        m = np.eye(4)
        m[j, j] = -1.0
        out.append((name, m))
    for name, a, b in _SWAPS:
        m = np.eye(4)
        m[[a, b]] = m[[b, a]]
        out.append((name, m))
    return out


class ActuatorCheck:
    """The rivals' difference states and their D_h, E_h per step (module docstring)."""

    def __init__(self, gain: GainFile, sel: NDArray[np.intp]) -> None:
        self.names = [n for n, _ in hypotheses()]
        bs = gain.meta.block_size
        n_u = gain.n_u
        self.available = n_u == 4 and bool(np.all(sel < bs))
        self._phi = np.ascontiguousarray(gain.Phi[:bs, :bs])
        gu = gain.Gamma_u[:bs]
        # the stacked forcing: Γ_u0 (M_h − I) Δu of every h as one (K·bs × 4) product
        self._b = np.vstack([gu @ (m - np.eye(4)) for _, m in hypotheses()]) if self.available else None
        self._sel = sel
        self._k = len(self.names)
        self._delta = np.zeros((bs, self._k))

    @property
    def n(self) -> int:
        return self._k

    def reset(self) -> None:
        """A segment starts: the rivals start where the running filter is (δ_h = 0)."""
        self._delta.fill(0.0)

    def run(self, nu: Array, w: Array, du: Array, ok: NDArray[np.bool_],
            blocks: list[tuple[int, int]]) -> tuple[Array, Array]:  # fmt: skip
        """:meth:`step` of k steps at once, per measurement group: ν (k, n_y), Δu (k, 4) (a step
        whose ``ok`` is False drives the rivals with Δu = 0), W block diagonal over ``blocks``
        (consecutive groups' index ranges [a, b), each b the next a); D_h and E_h of each step and
        group, (k, B, K) each (W's blocks are the groups': D_h = Σ_b D_{h,b}, E_h = Σ_b E_{h,b})."""
        k = nu.shape[0]
        assert self._b is not None
        forcing = (np.where(ok[:, None], du, 0.0) @ self._b.T).reshape(k, self._k, -1).transpose(0, 2, 1)
        deltas = np.empty((k + 1, *self._delta.shape))
        deltas[0] = self._delta
        phi = self._phi
        for i in range(k):
            np.matmul(phi, deltas[i], out=deltas[i + 1])
            deltas[i + 1] += forcing[i]
        self._delta = deltas[k].copy()
        # the blocks are consecutive groups: one product with W over their span, summed per block
        lo, hi = blocks[0][0], blocks[-1][1]
        starts = [a - lo for a, _ in blocks]
        cd = deltas[:k, self._sel[lo:hi], :]  # C δ_h over the span, (k, m, K)
        wcd = np.matmul(w[lo:hi, lo:hi], cd)
        e = np.add.reduceat(cd * wcd, starts, axis=1)
        d = 2.0 * np.add.reduceat(nu[:, lo:hi, None] * wcd, starts, axis=1) - e
        return d, e

    def step(self, nu: Array, w: Array, du: Array) -> tuple[list[float], list[float]]:
        """D_h and E_h of this step (ν before the step, W, the step's Δu), then δ_h⁺."""
        cd = self._delta[self._sel]  # C δ_h, (n_y, K)
        wcd = w @ cd
        e = np.einsum("ik,ik->k", cd, wcd)
        d = 2.0 * (nu @ wcd) - e
        assert self._b is not None
        self._delta = self._phi @ self._delta + (self._b @ du).reshape(self._k, -1).T
        return d.tolist(), e.tolist()
