"""The synthesis pipeline: airframe -> A(xi) -> augmented -> Galerkin -> H-infinity -> gain file.

`build_design` makes every intermediate object (kept for the studies and the tests);
`synthesize_gain` runs the H-infinity synthesis on it, discretizes at the runtime rate and
returns a `GainFile` (onboard.gain_file, the one contract with the runtime) with its evidence.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from importlib import metadata

import numpy as np

from offline_synth.airframe import Airframe
from offline_synth.augment import (
    ZETA_NAMES,
    AugmentConfig,
    AugmentedSystem,
    augment,
)
from offline_synth.discretize import DiscreteObserver, discretize_observer, zoh
from offline_synth.dynamics import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS
from offline_synth.errors import ConfigError
from offline_synth.gpc import Basis, GalerkinSystem, galerkin_system, make_basis
from offline_synth.gpc.expectations import xi_gram
from offline_synth.gpc_filter import FORMULATIONS, hinf_problem
from offline_synth.hinf import FilterProblem, HinfResult, synthesize
from offline_synth.hinf.decompose import decompose
from offline_synth.hinf.decomposed import Progress, SubReport, synthesize_decomposed
from offline_synth.hinf.structured import KroneckerProblem, kronecker_problem
from offline_synth.hinf.synthesize import synthesize_kronecker
from offline_synth.linearize import Linearization, linearize
from offline_synth.uncertainty import (
    PAPER_ENTRIES,
    UncertainModel,
    entries_model,
    nominal_model,
    params_model,
)
from onboard.gain_file import GainFile, GainMeta

METHODS = ("riccati", "lmi")
# Riccati route: dense Hamiltonian Schur; "structured": decomposed into independent subproblems
# (hinf/decomposed.py, issue #19); "structured_v1": the one-piece quasi-Newton of hinf/structured.py
# (issue #3, kept for comparison); "auto": structured above AUTO_DENSE_MAX states, else dense.
SOLVERS = ("dense", "structured", "structured_v1", "auto")
AUTO_DENSE_MAX = 600


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines a gain. Defaults: the paper's gPC case with the Riccati route."""

    uncertain_kind: str = "entries"  # "none" (nominal) | "entries" | "params"
    entries: tuple[tuple[int, int], ...] = PAPER_ENTRIES
    params: tuple[str, ...] = ()
    order: int = 2
    family: str = "hermite"
    rate_hz: float = 50.0
    method: str = "riccati"
    formulation: str = "blockwise"
    eps: float = 1e-2
    gamma_factor: float = 1.2
    q_reg: float = 1e-3
    eps_reg: float = 1e-2
    solver: str = "dense"
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def validate(self) -> None:
        if self.uncertain_kind not in ("none", "entries", "params"):
            raise ConfigError(f"unknown uncertain set kind {self.uncertain_kind!r}")
        if self.method not in METHODS:
            raise ConfigError(f"unknown method {self.method!r} ({', '.join(METHODS)})")
        if self.formulation not in FORMULATIONS:
            raise ConfigError(f"unknown formulation {self.formulation!r} ({', '.join(FORMULATIONS)})")
        if not (isinstance(self.order, int) and 0 <= self.order <= 6):
            raise ConfigError(f"order must be an integer 0..6, got {self.order!r}")
        if self.solver not in SOLVERS:
            raise ConfigError(f"unknown solver {self.solver!r} ({', '.join(SOLVERS)})")
        if self.solver in ("structured", "structured_v1") and (
            self.method != "riccati" or self.formulation != "blockwise"
        ):
            raise ConfigError("the structured solver needs the riccati method and the blockwise formulation")
        if not self.gamma_factor >= 1.0:
            raise ConfigError(f"gamma factor must be >= 1, got {self.gamma_factor!r}")
        self.augment.validate()

    def to_dict(self) -> dict[str, object]:
        return {
            "uncertain_kind": self.uncertain_kind,
            "entries": [list(e) for e in self.entries],
            "params": list(self.params),
            "order": self.order,
            "family": self.family,
            "rate_hz": self.rate_hz,
            "method": self.method,
            "formulation": self.formulation,
            "eps": self.eps,
            "gamma_factor": self.gamma_factor,
            "q_reg": self.q_reg,
            "eps_reg": self.eps_reg,
            "solver": self.solver,
            "augment": self.augment.to_dict(),
        }


@dataclass(frozen=True)
class Design:
    """The problem before synthesis: every intermediate, for analysis and tests."""

    config: SynthConfig
    lin: Linearization
    model: UncertainModel
    aug: AugmentedSystem  # at xi = 0 (the nominal augmented system)
    basis: Basis
    galerkin: GalerkinSystem
    problem: FilterProblem

    @property
    def n_y(self) -> int:
        return int(self.aug.C.shape[0])

    @property
    def block_size(self) -> int:
        return int(self.aug.A.shape[0])


@dataclass(frozen=True)
class SynthOutcome:
    design: Design
    result: HinfResult
    observer: DiscreteObserver
    gain: GainFile
    elapsed_s: float
    subproblems: tuple[SubReport, ...] = ()  # the structured route's subproblems (decomposed.py)
    sets_gamma: str = ""  # which of them sets gamma*


def uncertain_model(lin: Linearization, cfg: SynthConfig) -> UncertainModel:
    if cfg.uncertain_kind == "none":
        return nominal_model(lin)
    if cfg.uncertain_kind == "entries":
        return entries_model(lin, cfg.entries, cfg.family)
    return params_model(lin, cfg.params, cfg.family)


def _augment_term(M: np.ndarray, rows_extra: int, cols_extra: int) -> np.ndarray:
    """An uncertain term of A or B, padded with zero rows/cols for the (certain) zeta states."""
    out = np.zeros((M.shape[0] + rows_extra, M.shape[1] + cols_extra))
    out[: M.shape[0], : M.shape[1]] = M
    return out


def build_design(af: Airframe, cfg: SynthConfig, lin: Linearization | None = None) -> Design:
    """Eq. (27)-(41): the uncertain augmented system and its Galerkin projection."""
    cfg.validate()
    lin = linearize(af) if lin is None else lin
    model = uncertain_model(lin, cfg)
    if any(np.any(P != 0) for P in model.Pi_list):  # pragma: no cover - not for this model
        raise ConfigError("uncertain Pi is not supported (G would be uncertain)")
    aug = augment(model.A0, model.B0, model.Pi0, cfg.augment)
    basis = make_basis(model.n_xi, cfg.order if model.n_xi else 0, cfg.family)
    A_list = [_augment_term(Ak, 3, 3) for Ak in model.A_list]
    B_list = [_augment_term(Bk, 3, 0) for Bk in model.B_list]
    gs = galerkin_system(basis, aug.A, A_list, aug.B, B_list, aug.G, aug.C, aug.F, aug.L)
    problem = hinf_problem(gs, aug.C.shape[0], cfg.formulation, cfg.eps)
    return Design(cfg, lin, model, aug, basis, gs, problem)


def kronecker_design(design: Design) -> KroneckerProblem:
    """The blockwise design problem in Kronecker form, for the structured Riccati solver."""
    A_list = [_augment_term(Ak, 3, 3) for Ak in design.model.A_list]
    a = design.aug
    return kronecker_problem(design.basis.norms, xi_gram(design.basis), a.A, A_list, a.G, a.C, a.F, a.L)


def discretize_by_blocks(
    design: Design, kp: KroneckerProblem, result: HinfResult, rate_hz: float
) -> DiscreteObserver:
    """discretize.discretize_observer for a gain of the structured route, one subproblem at a time.

    A - K C is block diagonal in the subproblems of hinf/decompose.py (their structure was checked
    on the dense problem by the route's certificate, and K is zero between them), so
    expm([[A_cl, Bbar], [0, 0]] T) has Phi = blkdiag(expm(A_cl,s T)) and the rows of Gamma of
    subproblem s are those of its own ZOH with Bbar's rows (Eq. 42). The spectral radius is the
    largest over the blocks: max |eig Phi_s| up to 3 000 states, else exp(T max Re eig(A - K C))
    (eig expm(A T) = exp(eig(A) T)), the route's abscissa.
    """
    if not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise ConfigError(f"rate must be a positive number of Hz, got {rate_hz!r}")
    gs, K, n_y = design.galerkin, result.K, design.n_y
    nb, m = kp.block_size, kp.C0.shape[0]
    n, nu = gs.A.shape[0], gs.B.shape[1]
    dt = 1.0 / rate_hz
    Phi = np.zeros((n, n))
    Gam = np.zeros((n, nu + n_y))
    rho = 0.0
    for s in decompose(kp):
        r, mm = s.global_rows(nb), s.global_meas(m)
        A_cl = gs.A[np.ix_(r, r)] - K[np.ix_(r, mm)] @ gs.C[np.ix_(mm, r)]
        Phi_s, Gam_s = zoh(A_cl, np.hstack([gs.B[r, :], K[r, :n_y]]), dt)
        Phi[np.ix_(r, r)] = Phi_s
        Gam[r, :] = Gam_s
        if r.size <= 3000:
            rho = max(rho, float(np.max(np.abs(np.linalg.eigvals(Phi_s)))))
        else:
            rho = max(rho, float(np.exp(dt * result.spectral_abscissa)))
    return DiscreteObserver(Phi, Gam[:, :nu], Gam[:, nu:], float(rate_hz), rho)


def _version() -> str:
    try:
        return metadata.version("windgpc")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare tree
        return "0+unknown"


def wind_map(design: Design) -> np.ndarray:
    """Z_map: state -> gPC coefficients of the mean wind, coefficient-major (Eq. 41c, C_w = I)."""
    block = np.zeros((3, design.block_size))
    block[:, list(design.aug.wind_state_indices)] = np.eye(3)
    return np.kron(np.eye(design.basis.n_terms), block)


def resolve_solver(cfg: SynthConfig, n_states: int, n_xi: int) -> SynthConfig:
    """cfg with solver "auto" made concrete: structured above AUTO_DENSE_MAX states (blockwise
    Riccati gPC problems only), else dense. Other solvers are returned unchanged."""
    if cfg.solver != "auto":
        return cfg
    big = n_states > AUTO_DENSE_MAX and n_xi > 0
    ok = cfg.method == "riccati" and cfg.formulation == "blockwise"
    return replace(cfg, solver="structured" if big and ok else "dense")


def synthesize_gain(
    af: Airframe,
    cfg: SynthConfig,
    lin: Linearization | None = None,
    progress: Progress | None = None,
    log: Callable[[str], None] | None = None,
) -> SynthOutcome:
    """Run the whole pipeline and return the gain file contents with the synthesis evidence.

    progress(what, done, total) follows the structured route's units (decomposed.py); done = total
    = 0 announces a stage. log(line) gets the route's solver log."""
    t0 = time.perf_counter()
    if progress is not None:
        progress("Galerkin design", 0, 0)
    design = build_design(af, cfg, lin)
    cfg = resolve_solver(cfg, design.problem.n_states, design.model.n_xi)
    if progress is not None:
        progress(f"H-inf synthesis ({cfg.solver}, {design.problem.n_states} states)", 0, 0)
    design = replace(design, config=cfg)
    subproblems: tuple[SubReport, ...] = ()
    sets_gamma = ""
    kp: KroneckerProblem | None = None
    if cfg.solver == "structured" and design.model.n_xi > 0:
        kp = kronecker_design(design)
        out = synthesize_decomposed(
            kp, cfg.gamma_factor, cfg.q_reg, cfg.eps_reg, problem=design.problem, progress=progress, log=log
        )
        result, subproblems, sets_gamma = out.result, out.subproblems, out.sets_gamma
    elif cfg.solver == "structured_v1" and design.model.n_xi > 0:
        result = synthesize_kronecker(
            kronecker_design(design), cfg.gamma_factor, cfg.q_reg, cfg.eps_reg, problem=design.problem
        )
    else:
        result = synthesize(
            design.problem,
            method=cfg.method,  # type: ignore[arg-type]  # validated in SynthConfig
            gamma_factor=cfg.gamma_factor,
            q_reg=cfg.q_reg,
            eps_reg=cfg.eps_reg,
        )
    gs = design.galerkin
    if progress is not None:
        progress("discretize", 0, 0)
    if kp is None:
        obs = discretize_observer(gs.A, gs.B, gs.C, result.K, design.n_y, cfg.rate_hz)
    else:
        obs = discretize_by_blocks(design, kp, result, cfg.rate_hz)
    model = design.model
    meta = GainMeta(
        airframe_name=af.name,
        airframe_sha256=af.sha256,
        trim_airspeed_mps=design.lin.trim.airspeed_mps,
        trim_rho_kgpm3=design.lin.trim.rho_kg_m3,
        heading_convention="track frame: x along the current straight segment, z down",
        state_names=(*STATE_NAMES, *ZETA_NAMES),
        state_units=(*STATE_UNITS, "m/s", "m/s", "m/s"),
        input_names=INPUT_NAMES,
        input_units=INPUT_UNITS,
        measurement_names=cfg.augment.measurement_names(),
        measurement_units=cfg.augment.measurement_units(),
        actuator_mapping=af.actuators.to_dict(),
        uncertain_set=model.labels,
        basis_family=cfg.family if model.n_xi else "none",
        order=design.basis.order if model.n_xi else 0,
        rate_hz=cfg.rate_hz,
        gamma=result.gamma,
        gamma_opt=result.gamma_opt,
        method=result.method,
        formulation=cfg.formulation if model.n_xi else "nominal",
        regularization=dict(result.regularization),
        block_size=design.block_size,
        wind_state_indices=design.aug.wind_state_indices,
        windgpc_version=_version(),
    )
    multi = design.basis.multi_indices
    gain = GainFile(
        Phi=obs.Phi,
        Gamma_u=obs.Gamma_u,
        Gamma_y=obs.Gamma_y,
        Z_map=wind_map(design),
        norms=design.basis.norms,
        multi_indices=multi,
        x_trim=design.lin.trim.x,
        u_trim=design.lin.trim.u,
        meta=meta,
        extra={
            "synth_config": cfg.to_dict(),
            "hinf": result.to_metadata(),
            "trim": design.lin.trim.to_dict(),
            "uncertain_model": model.to_dict(),
            "observer_spectral_radius": obs.spectral_radius,
        },
    )
    return SynthOutcome(design, result, obs, gain, time.perf_counter() - t0, subproblems, sets_gamma)
