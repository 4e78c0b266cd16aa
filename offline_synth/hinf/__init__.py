"""H-infinity filter gain synthesis for a continuous LTI estimation problem (paper Section IV).

Routes: the gamma-iteration on the filter Riccati equation (riccati.py) and the paper's LMI,
Eq. (49)-(50) (lmi.py); an independent norm check (verify.py); one entry point `synthesize`.
"""

from offline_synth.hinf.lmi import LmiSolution, lmi_matrix, solve_lmi, synthesize_lmi
from offline_synth.hinf.problem import (
    ErrorSystem,
    FilterProblem,
    axis_mode_basis,
    balancing_scaling,
    noise_regularization,
    spectral_abscissa,
)
from offline_synth.hinf.result import HinfResult, RouteSolution
from offline_synth.hinf.riccati import (
    GammaIteration,
    RiccatiSolution,
    gamma_iteration,
    solve_filter_riccati,
    synthesize_riccati,
)
from offline_synth.hinf.synthesize import synthesize, verified_result
from offline_synth.hinf.verify import FrequencyResponse, NormResult, hinf_norm, sweep_norm

__all__ = [
    "ErrorSystem",
    "FilterProblem",
    "FrequencyResponse",
    "GammaIteration",
    "HinfResult",
    "LmiSolution",
    "NormResult",
    "RiccatiSolution",
    "RouteSolution",
    "axis_mode_basis",
    "balancing_scaling",
    "gamma_iteration",
    "hinf_norm",
    "lmi_matrix",
    "noise_regularization",
    "solve_filter_riccati",
    "solve_lmi",
    "spectral_abscissa",
    "sweep_norm",
    "synthesize",
    "synthesize_lmi",
    "synthesize_riccati",
    "verified_result",
]
