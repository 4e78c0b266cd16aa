"""General generalized-polynomial-chaos (gPC) library (paper Sections III.C–III.E).

Wiener–Askey families (:mod:`.basis`), total-degree multi-indices in graded lexicographic
order and the multivariate basis (:mod:`.multiindex`), exact expectations of basis products
(:mod:`.expectations`) and the Galerkin projection of affine-in-ξ linear systems with the
statistics of expanded quantities (:mod:`.galerkin`).
"""

from offline_synth.gpc.basis import Family, family
from offline_synth.gpc.expectations import (
    basis_mean,
    gram,
    hermite_triple_closed_form,
    legendre_triple_closed_form,
    tensor_quadrature,
    triple_product,
    xi_gram,
)
from offline_synth.gpc.galerkin import (
    GalerkinSystem,
    covariance,
    galerkin_system,
    kronecker_terms,
    mass_matrix,
    mean,
    project_constant,
    project_input,
    project_matrix,
    project_output,
    stack,
    unstack,
    variance,
)
from offline_synth.gpc.multiindex import Basis, graded_lex_indices, make_basis, n_terms

__all__ = [
    "Basis",
    "Family",
    "GalerkinSystem",
    "basis_mean",
    "covariance",
    "family",
    "galerkin_system",
    "graded_lex_indices",
    "gram",
    "hermite_triple_closed_form",
    "kronecker_terms",
    "legendre_triple_closed_form",
    "make_basis",
    "mass_matrix",
    "mean",
    "n_terms",
    "project_constant",
    "project_input",
    "project_matrix",
    "project_output",
    "stack",
    "tensor_quadrature",
    "triple_product",
    "unstack",
    "variance",
    "xi_gram",
]
