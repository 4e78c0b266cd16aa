"""The structured route at scale (issue #19): decompose, solve each distinct subproblem, certify.

For the blockwise gPC problem in Kronecker form (structured.KroneckerProblem):

1. `decompose.decompose` splits it exactly into independent subproblems (J, S): one per closed
   state set S of a block (longitudinal / lateral for an airframe in straight and level flight)
   and per multi-index beta of the variables that do not act on S (decompose.py, facts 1-2);
   subproblems equal up to their weight scale share one solve.
2. gamma* of every distinct subproblem: the dense gamma-iteration (riccati.py, rel_tol 1e-4,
   q on the near-axis modes of the subproblem's gPC A, as the dense route) up to dense_max
   states (300: its 16 Hamiltonian-Schur solves cost ~ 16 x 25 (2n)^3 flops), else
   iterative.IterativeSubSolver (an upper bound within search_rel_tol; 0.2-0.35 % above the
   dense gamma* on the MTD cases of bench_synth.py up to 840 states);
   gamma*(whole) = max over subproblems of sqrt(c) gamma*(its representative) (Eq. (D1)).
3. the operating level gamma = gamma_factor gamma*(whole); every subproblem's central P, K at
   gamma / sqrt(c) of its representative; (K, P) of the whole by blocks (Eq. (D2)).
4. the evidence on the *unregularized dense* whole problem (certify_blocks): its block structure
   checked entry by entry, then the bounded-real certificate (certificate.py) of every distinct
   block with its P and, when every block has <= 600 states, their Hamiltonian-bisection norms
   (verify.py); certify="dense" runs certificate.py on the whole assembled (K, P) instead, as
   synthesize.synthesize_kronecker does. Neither assumes the decomposition: a wrong split would
   fail them.

The report lists every distinct subproblem with its gamma*, which shows where gamma* comes
from (`SubReport`, the CLI's and bench_synth.py's table).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from offline_synth.errors import ConfigError, SynthesisError
from offline_synth.hinf.certificate import bounded_real_certificate, require_certified
from offline_synth.hinf.decompose import Subproblem, assemble, decompose
from offline_synth.hinf.iterative import IterativeSubSolver
from offline_synth.hinf.problem import FilterProblem, FloatArray, balancing_scaling, noise_regularization
from offline_synth.hinf.result import HinfResult
from offline_synth.hinf.riccati import gamma_iteration, solve_filter_riccati
from offline_synth.hinf.structured import KroneckerProblem
from offline_synth.hinf.verify import hinf_norm

VERIFY_REL_TOL = 1e-3  # as synthesize.py: the achieved norm may exceed gamma by this much
Progress = Callable[[str, int, int], None]  # (what is being done, units done, units in all)


class DenseSubSolver:
    """gamma* and P, K of one subproblem by the dense route (riccati.synthesize_riccati's steps)."""

    method = "dense"

    def __init__(self, kp: KroneckerProblem, q_reg: float, eps_reg: float, rel_tol: float = 1e-4) -> None:
        problem = kp.to_filter_problem()
        reg_problem, self.regularization = noise_regularization(problem, q_reg, eps_reg, q_mode="axis")
        if self.regularization["rank_deficient_channels"] > 0 and eps_reg == 0.0:
            raise SynthesisError(
                "Riccati H-inf: R = F F' is singular (noise-free measurements); use eps_reg > 0"
            )
        self.scale = balancing_scaling(reg_problem)
        self.problem = reg_problem.state_transformed(self.scale)
        it = gamma_iteration(self.problem, rel_tol=rel_tol)
        self.gamma_star, self.gamma_infeasible = it.gamma_opt, it.gamma_infeasible
        self.steps = it.solves

    def release(self) -> None:
        """Nothing to free: the dense solver keeps no solutions."""

    def solve(self, gamma: float) -> tuple[FloatArray, FloatArray, float]:
        op = solve_filter_riccati(self.problem, gamma)
        self.steps += 1
        if not op.feasible or op.K is None or op.P is None:
            raise SynthesisError(
                f"Riccati H-inf: infeasible at the operating gamma {gamma:.6g} ({op.reason})"
            )
        s = self.scale
        return s[:, None] * op.K, s[:, None] * op.P * s[None, :], op.residual_rel


@dataclass(frozen=True)
class SubReport:
    """One distinct subproblem: its shape, how many copies, its gamma* and operating solve.

    gamma_star: of the copy with the largest weight scale (the one that can set the max);
    gamma_eff: the level its representative was solved at for that copy; gain_norm: ||K|| of
    that copy at the operating gamma; time_s: its search and solves [s] (wall)."""

    label: str
    n_terms: int
    n_block_states: int
    n_variables: int
    copies: int
    scales: tuple[float, ...]
    method: str
    gamma_star: float
    gamma_eff: float
    gain_norm: float
    steps: int
    time_s: float
    states: tuple[int, ...] = ()  # the block states S (indices into one block)


@dataclass(frozen=True)
class DecomposedResult:
    result: HinfResult
    subproblems: tuple[SubReport, ...]
    sets_gamma: str  # label of the subproblem whose gamma* is the whole's


def _group(subs: list[Subproblem]) -> dict[str, list[Subproblem]]:
    groups: dict[str, list[Subproblem]] = {}
    for s in subs:
        groups.setdefault(s.key, []).append(s)
    return groups


def synthesize_decomposed(
    kp: KroneckerProblem,
    gamma_factor: float = 1.2,
    q_reg: float = 1e-3,
    eps_reg: float = 1e-2,
    *,
    dense_max: int = 300,
    search_rel_tol: float = 5e-3,
    hamiltonian_verify_max: int = 600,
    problem: FilterProblem | None = None,
    certify: str = "blocks",
    progress: Progress | None = None,
    log: Callable[[str], None] | None = None,
) -> DecomposedResult:
    """The gain of the blockwise problem at gamma_factor * gamma*, verified (module docstring).

    `problem` is the dense whole problem (kp.to_filter_problem() if None) for the evidence;
    certify "blocks" (certify_blocks: the dense problem's block structure checked entry by entry,
    then certificate.py on every distinct block) or "dense" (certificate.py on the whole, O(n^3)).
    SynthesisError if A - K C is not stable or the bound is not certified.
    """
    if not (math.isfinite(gamma_factor) and gamma_factor >= 1.0):
        raise ConfigError(f"H-inf: gamma_factor must be >= 1, got {gamma_factor}")
    if certify not in ("blocks", "dense"):
        raise ConfigError(f"H-inf structured: certify must be 'blocks' or 'dense', not {certify!r}")
    t0 = time.perf_counter()
    say = log or (lambda _m: None)
    subs = decompose(kp)
    groups = _group(subs)
    ops_total = len(groups) + len({(s.key, s.scale) for s in subs}) + 1
    done = 0

    def tick(what: str) -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(what, done, ops_total)

    if progress is not None:
        progress(f"{len(subs)} subproblems, {len(groups)} distinct", 0, ops_total)
    solvers: dict[str, DenseSubSolver | IterativeSubSolver] = {}
    times: dict[str, float] = {}
    g_star, sets = 0.0, ""
    for key, members in sorted(groups.items(), key=lambda kv: kv[1][0].n_states):
        rep = members[0]
        ts = time.perf_counter()
        say(f"subproblem {rep.label()}: {rep.n_states} states, {len(members)} copies")
        solver: DenseSubSolver | IterativeSubSolver
        if rep.n_states <= dense_max:
            solver = DenseSubSolver(rep.kp, q_reg, eps_reg)
        else:
            solver = IterativeSubSolver(rep.kp, q_reg, eps_reg, search_rel_tol=search_rel_tol, log=say)
        solvers[key] = solver
        times[key] = time.perf_counter() - ts
        for s in members:
            g = math.sqrt(s.scale / rep.scale) * solver.gamma_star
            if g > g_star:
                g_star, sets = g, s.label() + f", weight scale {s.scale:g}"
        tick(f"gamma* {rep.label()}")
    gamma = gamma_factor * g_star
    blocks: list[tuple[FloatArray, FloatArray]] = []
    cache: dict[tuple[str, float], tuple[FloatArray, FloatArray, float]] = {}
    residual = 0.0
    for s in subs:
        rep = groups[s.key][0]
        ck = (s.key, s.scale)
        if ck not in cache:
            ts = time.perf_counter()
            cache[ck] = solvers[s.key].solve(gamma * math.sqrt(rep.scale / s.scale))
            times[s.key] += time.perf_counter() - ts
            tick(f"operating solve {s.label()}")
        K_s, P_s, res = cache[ck]
        residual = max(residual, res)
        blocks.append((K_s, P_s))
    reports = _reports(groups, solvers, cache, times, gamma)
    for solver in solvers.values():
        solver.release()
    dense = kp.to_filter_problem() if problem is None else problem
    if certify == "dense":
        K, P = assemble(kp, subs, blocks)
        cert = bounded_real_certificate(dense, K, P, gamma)
        del P
        ev = Evidence(cert.certified, cert.bound, cert.delta, cert.stable_lyapunov, cert.spectral_abscissa,
                      cert.abscissa_method, cert.dc_gain, math.nan, 0.0)  # fmt: skip
        if dense.n_states <= hamiltonian_verify_max:
            err = dense.error_system(K)
            ev = replace(ev, hinf_norm=hinf_norm(err.A_e, err.B_e, err.C_e).norm)
    else:
        ev = certify_blocks(dense, kp, subs, cache, gamma, hamiltonian_verify_max)
        K, _ = assemble(kp, subs, [(Ks, np.zeros((0, 0))) for Ks, _P in blocks], with_P=False)
    del blocks
    cache.clear()
    require_certified(ev, gamma, "structured")
    achieved, ham = ev.bound, ev.hinf_norm
    if math.isfinite(ham):
        if not ham <= gamma * (1.0 + VERIFY_REL_TOL):
            raise SynthesisError(
                f"H-inf riccati (structured): verified norm {ham:.6g} exceeds the bound gamma={gamma:.6g}"
            )
        achieved = ham
    tick("certificate")
    steps = sum(r.steps for r in reports)
    reg = _regularization(solvers, groups)
    diagnostics = {
        "n_states": float(kp.n_states),
        "subproblems": float(len(subs)),
        "subproblems_distinct": float(len(groups)),
        "largest_subproblem_states": float(max(s.n_states for s in subs)),
        "solver_steps": float(steps),
        "certificate_bound": ev.bound,
        "certificate_delta": ev.delta,
        "certificate_by_blocks": 1.0 if certify == "blocks" else 0.0,
        "block_structure_deviation": ev.structure_deviation,
        "lyapunov_stable": 1.0 if ev.stable_lyapunov else 0.0,
        "abscissa_dense": 1.0 if ev.abscissa_method.startswith("dense eigvals") else 0.0,
        "hinf_norm_hamiltonian": ham,
        "norm_lower_bound_dc": ev.dc_gain,
    }
    how = ("Hamiltonian bisection + " if math.isfinite(ham) else "") + (
        "bounded-real certificate per block (block structure checked)" if certify == "blocks"
        else "bounded-real certificate"
    )  # fmt: skip
    result = HinfResult(
        K=K, gamma=gamma, gamma_opt=g_star, gamma_factor=gamma_factor, method="riccati",
        solver_status=f"converged (decomposed: {len(groups)} distinct of {len(subs)} subproblems); "
        f"verified by {how}",
        solve_time_s=time.perf_counter() - t0, residual=residual, spectral_abscissa=ev.spectral_abscissa,
        hinf_norm_verified=achieved, regularization=reg, iterations=steps, diagnostics=diagnostics,
    )  # fmt: skip
    return DecomposedResult(result, reports, sets)


def _reports(
    groups: dict[str, list[Subproblem]],
    solvers: dict[str, DenseSubSolver | IterativeSubSolver],
    cache: dict[tuple[str, float], tuple[FloatArray, FloatArray, float]],
    times: dict[str, float],
    gamma: float,
) -> tuple[SubReport, ...]:
    out = []
    for key, members in groups.items():
        rep = members[0]
        scales = tuple(sorted({s.scale for s in members}))
        top = scales[-1]
        out.append(
            SubReport(
                label=rep.label(), n_terms=int(rep.terms.size), n_block_states=int(rep.states.size),
                n_variables=int(rep.variables.size), copies=len(members), scales=scales,
                method=solvers[key].method,
                gamma_star=math.sqrt(top / rep.scale) * solvers[key].gamma_star,
                gamma_eff=gamma * math.sqrt(rep.scale / top),
                gain_norm=max(float(np.linalg.norm(cache[(key, c)][0], 2)) for c in scales),
                steps=int(solvers[key].steps), time_s=times[key], states=tuple(int(i) for i in rep.states),
            )
        )  # fmt: skip
    out.sort(key=lambda r: -r.gamma_star)
    return tuple(out)


def _regularization(
    solvers: dict[str, DenseSubSolver | IterativeSubSolver], groups: dict[str, list[Subproblem]]
) -> dict[str, float]:
    """q, eps as used; the direction and channel counts summed over every subproblem copy."""
    out = {"q": 0.0, "q_directions": 0.0, "eps": 0.0, "eps_channels": 0.0, "rank_deficient_channels": 0.0}
    for key, solver in solvers.items():
        reg = solver.regularization
        out["q"] = max(out["q"], float(reg.get("q", 0.0)))
        out["eps"] = max(out["eps"], float(reg.get("eps", 0.0)))
        for name in ("q_directions", "eps_channels", "rank_deficient_channels"):
            out[name] += float(reg.get(name, 0.0)) * len(groups[key])
    return out


@dataclass(frozen=True)
class Evidence:
    """The checks of a gain's bound: certificate.Certificate's fields for the whole system, the
    Hamiltonian-bisection norm (nan if not computed) and the block-structure deviation."""

    certified: bool
    bound: float
    delta: float
    stable_lyapunov: bool
    spectral_abscissa: float
    abscissa_method: str
    dc_gain: float
    hinf_norm: float
    structure_deviation: float


def _labels(size: int, groups: list[np.ndarray]) -> np.ndarray:
    lab = np.full(size, -1, dtype=np.int64)
    for i, idx in enumerate(groups):
        lab[idx] = i
    return lab


def _outside(M: FloatArray, rows: np.ndarray, cols: np.ndarray, skip_unlabelled_rows: bool = False) -> float:
    """max |M_ij| over the entries whose row and column belong to different subproblems."""
    worst = 0.0
    tile = max(1, (8 * 2**20) // max(1, M.shape[1]))
    for r0 in range(0, M.shape[0], tile):
        r1 = min(M.shape[0], r0 + tile)
        off = rows[r0:r1, None] != cols[None, :]
        if skip_unlabelled_rows:
            off &= rows[r0:r1, None] >= 0
        if off.any():
            worst = max(worst, float(np.max(np.abs(M[r0:r1]) * off)))
    return worst


def certify_blocks(
    dense: FilterProblem,
    kp: KroneckerProblem,
    subs: list[Subproblem],
    solutions: dict[tuple[str, float], tuple[FloatArray, FloatArray, float]],
    gamma: float,
    hamiltonian_verify_max: int,
) -> Evidence:
    """The bound of the assembled gain from its blocks, with the block structure checked.

    1. On the dense whole problem: every entry of A, G, C, F, L that couples two subproblems is
       0 (F rows of measurements that meet no state are skipped: their K columns are 0), and
       every subproblem's block equals the matrices its solution was certified on. Then the error
       system is block diagonal too (K is, by construction), so ||T||inf = max over blocks,
       the closed loop's spectrum is the union of the blocks' spectra and the DC gain the max.
    2. certificate.bounded_real_certificate on every distinct (subproblem, weight scale) with
       its own P at gamma; verify.hinf_norm on each when all have <= hamiltonian_verify_max
       states. structure_deviation: the largest |entry| found in 1 (0.0 in exact arithmetic).
    """
    nb, m, q, nz = kp.block_size, kp.C0.shape[0], kp.G0.shape[1], kp.L0.shape[0]
    n_p = kp.n_terms
    lab_x = _labels(kp.n_states, [s.global_rows(nb) for s in subs])
    lab_y = _labels(m * n_p, [s.global_meas(m) for s in subs])
    lab_q = _labels(q * n_p, [(s.terms[:, None] * q + s.noise[None, :]).reshape(-1) for s in subs])
    lab_z = _labels(nz * n_p, [(s.terms[:, None] * nz + s.outs[None, :]).reshape(-1) for s in subs])
    dev = max(
        _outside(dense.A, lab_x, lab_x),
        _outside(dense.G, lab_x, lab_q),
        _outside(dense.C, lab_y, lab_x),
        _outside(dense.F, lab_y, lab_q, skip_unlabelled_rows=True),
        _outside(dense.L, lab_z, lab_x),
    )
    certified_on: dict[tuple[str, float], FilterProblem] = {}
    for s in subs:
        ck = (s.key, s.scale)
        ref = certified_on.setdefault(ck, s.kp.to_filter_problem())
        r, mm = s.global_rows(nb), s.global_meas(m)
        nn = (s.terms[:, None] * q + s.noise[None, :]).reshape(-1)
        zz = (s.terms[:, None] * nz + s.outs[None, :]).reshape(-1)
        for name, rr, cc in (("A", r, r), ("G", r, nn), ("C", mm, r), ("F", mm, nn), ("L", zz, r)):
            block = getattr(dense, name)[np.ix_(rr, cc)]
            dev = max(dev, float(np.max(np.abs(block - getattr(ref, name)), initial=0.0)))
    scale = max(float(np.max(np.abs(dense.A))), 1.0)
    if dev > 1e-12 * scale:
        raise SynthesisError(
            f"H-inf riccati (structured): the dense problem is not the direct sum of its subproblems "
            f"(deviation {dev:.3g})"
        )
    bound, delta, lyap, absc, dc, ham = 0.0, 0.0, True, -math.inf, 0.0, 0.0
    certified, how = True, "dense eigvals (per block)"
    do_ham = all(s.n_states <= hamiltonian_verify_max for s in subs)
    for ck, prob in certified_on.items():
        K_s, P_s, _res = solutions[ck]
        c = bounded_real_certificate(prob, K_s, P_s, gamma)
        certified &= c.certified
        bound, delta = max(bound, c.bound), max(delta, c.delta) if c.certified else math.nan
        lyap &= c.stable_lyapunov
        absc, dc = max(absc, c.spectral_abscissa), max(dc, c.dc_gain)
        if not c.abscissa_method.startswith("dense"):
            how = c.abscissa_method + " (largest block)"
        if do_ham:
            err = prob.error_system(K_s)
            ham = max(ham, hinf_norm(err.A_e, err.B_e, err.C_e).norm)
    return Evidence(certified, bound if certified else math.inf, delta, lyap, absc, how, dc,
                    ham if do_ham else math.nan, dev)  # fmt: skip
