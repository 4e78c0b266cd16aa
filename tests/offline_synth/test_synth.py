"""Tests of the synthesis pipeline on the MTD design (offline_synth.synth, issue #3 Acceptance).

Expected values and their sources:
- the Galerkin system of the design against A(xi) of the uncertain model evaluated at tensor
  Gauss quadrature nodes (Eq. (40)-(41) as expectations; the rule is exact for the degrees);
- gamma* by the two routes (Riccati gamma-iteration and the LMI of Eq. (49)) on the *same*
  problem: the bounded real lemma says they are one number;
- the achieved H-infinity norm of the unregularized error system (Eq. (44)-(45)) by two methods
  separate from the synthesis: Hamiltonian bisection and a dense frequency sweep;
- the shipped gain files: regenerated from the inputs recorded in their own metadata;
- the gain file format definition in onboard/gain_file.py (each bad file, its error).

What separates the LMI's gamma* from the Riccati route's (measured, this machine): the Riccati
route regularizes the problem with process noise q = 1e-3 (SynthConfig.q_reg) along the
near-imaginary-axis modes of A (q_mode "axis": the 3 positions, the heading and the 3
mean-wind integrators -- 7 directions in the nominal design), which the LMI does not by
default. That q raises the nominal gamma* by 30 % (0.3046 -> 0.3957). Solved like for like,
the two routes agree to 1e-4: LMI with the same q (lmi_regularize=True) 0.395714 vs Riccati
0.395746; LMI unregularized 0.304554 vs Riccati at q = 1e-9 0.304566. Same on the gPC design.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.polynomial import hermite_e, legendre

from offline_synth.airframe import load_airframe
from offline_synth.augment import AugmentConfig, augment
from offline_synth.cli import main as synth_main
from offline_synth.hinf import FilterProblem, hinf_norm, sweep_norm, synthesize
from offline_synth.hinf.lmi import synthesize_lmi
from offline_synth.hinf.riccati import synthesize_riccati
from offline_synth.linearize import linearize
from offline_synth.synth import Design, SynthConfig, SynthOutcome, build_design, synthesize_gain
from onboard.errors import GainFileError
from onboard.gain_file import ARRAY_NAMES, META_KEY, GainFile, read_gain_file, write_gain_file

REPO = Path(__file__).resolve().parents[2]
SHIPPED = {"nominal": REPO / "onboard" / "data" / "mtd_nominal.npz",
           "gpc": REPO / "onboard" / "data" / "mtd_gpc.npz",
           "nominal_va": REPO / "onboard" / "data" / "mtd_nominal_va.npz",  # + airspeed (defaults)
           "gpc_va": REPO / "onboard" / "data" / "mtd_gpc_va.npz"}  # fmt: skip


@pytest.fixture(scope="module")
def af():  # type: ignore[no-untyped-def]
    return load_airframe()


@pytest.fixture(scope="module")
def lin(af):  # type: ignore[no-untyped-def]
    return linearize(af)


def config_from_metadata(doc: dict) -> SynthConfig:
    """The SynthConfig recorded in a gain file's extra["synth_config"] (SynthConfig.to_dict)."""
    sc = dict(doc)
    aug = dict(sc.pop("augment"))
    aug["state_output_weights"] = {int(k): float(v) for k, v in aug["state_output_weights"].items()}
    sc["entries"] = tuple(tuple(int(x) for x in e) for e in sc["entries"])
    sc["params"] = tuple(sc["params"])
    return SynthConfig(**sc, augment=AugmentConfig(**aug))


@pytest.fixture(scope="module")
def regenerated(af) -> dict[str, tuple[GainFile, SynthOutcome]]:  # type: ignore[no-untyped-def]
    """Each shipped gain file and the outcome of re-running the synthesis from its metadata."""
    out = {}
    for name, path in SHIPPED.items():
        shipped = read_gain_file(path)
        out[name] = (shipped, synthesize_gain(af, config_from_metadata(shipped.extra["synth_config"])))
    return out


# ------------------------------------------------------------------ 1. Galerkin vs quadrature


def _gauss_rule(families: tuple[str, ...], n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Tensor Gauss rule for the probability measure of each xi_k (numpy's rules, independent
    of offline_synth.gpc): probabilists' Gauss-Hermite / sqrt(2 pi), Gauss-Legendre / 2."""
    rules = []
    for fam in families:
        if fam == "hermite":
            x, w = hermite_e.hermegauss(n_points)
            rules.append((x, w / math.sqrt(2.0 * math.pi)))
        else:
            x, w = legendre.leggauss(n_points)
            rules.append((x, w / 2.0))
    nodes = np.array(list(itertools.product(*[r[0] for r in rules])))
    weights = np.array([math.prod(c) for c in itertools.product(*[r[1] for r in rules])])
    return nodes, weights


@pytest.mark.parametrize(
    "cfg",
    [
        SynthConfig(),  # the paper's case: A(7,7), A(9,7), A(11,7), Hermite, p = 2 (150 states)
        SynthConfig(uncertain_kind="params", params=("CXde", "Cmde", "CYb"), family="legendre",
                    order=2),  # correlated entries, uncertain B too (CXde, Cmde move B)
    ],
    ids=["paper-entries-hermite", "params-legendre"],
)
def test_design_galerkin_system_against_quadrature(af, lin, cfg: SynthConfig) -> None:  # type: ignore[no-untyped-def]
    """Source: Eq. (40)-(41) as expectations, evaluated at quadrature nodes. Block (i, j) of the
    design's normalized Galerkin A is E{phi_i phi_j A_A(xi)} / <phi_i^2>, with A_A(xi) made by
    `augment` from the uncertain model's A(xi), B(xi) at each node; likewise B, G, C, F, L.
    p + 2 points per variable integrate degree 2p + 3 >= 2p + 1 exactly; 1e-10."""
    design = build_design(af, cfg, lin)
    basis, gs, model = design.basis, design.galerkin, design.model
    n_p, n = basis.n_terms, design.block_size
    nodes, w = _gauss_rule(basis.family_names, cfg.order + 2)
    phi = basis.evaluate(nodes)  # (Q, N_p)
    augs = [augment(model.A_at(x), model.B_at(x), model.Pi0, cfg.augment) for x in nodes]
    inv_norm = 1.0 / basis.norms

    def proj2(mats: list[np.ndarray]) -> np.ndarray:  # E{phi_i phi_j M} / <phi_i^2>
        e = np.einsum("q,qi,qj,qab->iajb", w, phi, phi, np.array(mats))
        return (inv_norm[:, None, None, None] * e).reshape(n_p * mats[0].shape[0], -1)

    def proj1(mats: list[np.ndarray]) -> np.ndarray:  # E{phi_i M} / <phi_i^2>
        e = np.einsum("q,qi,qab->iab", w, phi, np.array(mats))
        return (inv_norm[:, None, None] * e).reshape(n_p * mats[0].shape[0], -1)

    for name, ref in [
        ("A", proj2([a.A for a in augs])),
        ("B", proj1([a.B for a in augs])),
        ("G", proj1([a.G for a in augs])),
        ("C", proj2([a.C for a in augs])),
        ("F", proj1([a.F for a in augs])),
        ("L", proj2([a.L for a in augs])),
    ]:
        got = getattr(gs, name)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10 * max(1.0, float(np.abs(ref).max())),
                                   err_msg=name)  # fmt: skip
    if cfg.uncertain_kind == "params":  # the case is meant to exercise an uncertain B
        assert np.abs(gs.B[n:]).max() > 1e-6
    # The H-inf problem (blockwise, Eq. (51)-(52)): G = I (x) G0, F = I (x) F0, L weighted by
    # sqrt(<phi_j^2>) per coefficient.
    a0 = design.aug
    P = design.problem
    np.testing.assert_array_equal(P.A, gs.A)
    np.testing.assert_array_equal(P.G, np.kron(np.eye(n_p), a0.G))
    np.testing.assert_array_equal(P.F, np.kron(np.eye(n_p), a0.F))
    np.testing.assert_allclose(P.L, np.kron(np.diag(np.sqrt(basis.norms)), a0.L), atol=1e-15)


def test_paper_entries_are_the_only_uncertain_entries(lin) -> None:  # type: ignore[no-untyped-def]
    """Source: Eq. (26)-(28): A(xi) = A0 + sum_k sigma(A_pq) xi_k E_pq, sigma from the
    linearization's Table 3 column (lin.A_std), 1-based (row, col)."""
    from offline_synth.uncertainty import entries_model

    model = entries_model(lin, ((7, 7), (9, 7), (11, 7)))
    xi = np.array([0.3, -1.2, 2.0])
    D = model.A_at(xi) - lin.A
    expect = np.zeros_like(D)
    for x, (r, c) in zip(xi, ((7, 7), (9, 7), (11, 7))):
        expect[r - 1, c - 1] = x * lin.A_std[r - 1, c - 1]
    np.testing.assert_allclose(D, expect, rtol=1e-15, atol=0)


# ------------------------------------------------------------------ 2. LMI vs Riccati gamma*

LON_X = (0, 2, 4, 6, 8, 10, 12, 14)  # X_N, X_D, theta, u_r, w_r, q, zeta_N, zeta_D
LON_Y = (0, 2, 4, 7)  # X_N, X_D, theta, q
LON_ETA = (0, 2, 3, 5, 7, 10, 12, 14)  # dw_N, dw_D, their 4 sensor noises, u_r / w_r disturbances
LON_Z = (0, 2)  # mean wind N, D


def longitudinal_problem(design: Design) -> tuple[FilterProblem, FilterProblem]:
    """The design's blockwise gPC problem split into its longitudinal and lateral parts.

    At straight and level trim the MTD linear model decouples (A, G, C, F, L have no
    longitudinal-lateral entries), and A(7,7), A(9,7), A(11,7) are longitudinal, so the gPC
    problem is block diagonal in (lon, lat) within every coefficient block; checked here.
    """
    P, n_p = design.problem, design.basis.n_terms
    n_eta = P.n_noise // n_p

    def idx(sub: tuple[int, ...], size: int) -> tuple[list[int], list[int]]:
        inside = [j * size + i for j in range(n_p) for i in sub]
        return inside, [i for i in range(n_p * size) if i not in set(inside)]

    (xa, xb), (ya, yb) = idx(LON_X, 15), idx(LON_Y, 9)
    (ea, eb), (za, zb) = idx(LON_ETA, n_eta), idx(LON_Z, 3)
    for M, rows, cols in ((P.A, (xa, xb), (xa, xb)), (P.G, (xa, xb), (ea, eb)),
                          (P.C, (ya, yb), (xa, xb)), (P.F, (ya, yb), (ea, eb)),
                          (P.L, (za, zb), (xa, xb))):  # fmt: skip
        assert not np.any(M[np.ix_(rows[0], cols[1])]) and not np.any(M[np.ix_(rows[1], cols[0])])

    def sub(x: list[int], y: list[int], e: list[int], z: list[int]) -> FilterProblem:
        return FilterProblem(A=P.A[np.ix_(x, x)], G=P.G[np.ix_(x, e)], C=P.C[np.ix_(y, x)],
                             F=P.F[np.ix_(y, e)], L=P.L[np.ix_(z, x)])  # fmt: skip

    return sub(xa, ya, ea, za), sub(xb, yb, eb, zb)


def test_lmi_and_riccati_gamma_star_agree_nominal(af, lin) -> None:  # type: ignore[no-untyped-def]
    """Source: bounded real lemma -- the Riccati equation and LMI (49) characterize the same
    gamma*. On the nominal MTD problem (15 states), like for like within 2 %:
    (a) both with the Riccati route's regularization q = 1e-3 on the near-axis modes;
    (b) both unregularized (the Riccati route at q = 1e-9, its limit q -> 0).
    The default Riccati route vs the plain LMI differ by more than 20 %: that named
    regularization, q, is what separates them (measured: 0.3957 vs 0.3046)."""
    P = build_design(af, SynthConfig(uncertain_kind="none"), lin).problem
    ric_q = synthesize_riccati(P, 1.0, q_reg=1e-3, q_mode="axis")
    lmi_q = synthesize_lmi(P, 1.0, regularize=True, q_reg=1e-3, eps_reg=1e-2, q_mode="axis")
    ric_0 = synthesize_riccati(P, 1.0, q_reg=1e-9, q_mode="axis")
    lmi_0 = synthesize_lmi(P, 1.0)
    assert ric_q.regularization["q"] == lmi_q.regularization["q"] == 1e-3
    assert ric_q.regularization["q_directions"] == lmi_q.regularization["q_directions"] == 7
    assert abs(lmi_q.gamma_opt / ric_q.gamma_opt - 1.0) < 0.02
    assert abs(lmi_0.gamma_opt / ric_0.gamma_opt - 1.0) < 0.02
    assert ric_q.gamma_opt / lmi_0.gamma_opt > 1.2


def test_lmi_and_riccati_gamma_star_agree_small_gpc(af, lin) -> None:  # type: ignore[no-untyped-def]
    """Source: bounded real lemma, as above, on a small gPC case: uncertain A(9,7), order 1,
    blockwise (30 states). Its longitudinal half (16 states) carries the whole gamma* (the
    H-inf norm of a block-diagonal system is the max over blocks; checked by the Riccati route
    on the full 30-state problem), and is small enough for the LMI here. Like for like
    (same q = 1e-3, and both unregularized): within 2 %."""
    design = build_design(af, SynthConfig(entries=((9, 7),), order=1), lin)
    lon, lat = longitudinal_problem(design)
    full = synthesize_riccati(design.problem, 1.0)
    ric_lon = synthesize_riccati(lon, 1.0)
    ric_lat = synthesize_riccati(lat, 1.0)
    assert abs(full.gamma_opt / max(ric_lon.gamma_opt, ric_lat.gamma_opt) - 1.0) < 2e-4
    assert ric_lon.gamma_opt > ric_lat.gamma_opt
    lmi_q = synthesize_lmi(lon, 1.0, regularize=True, q_reg=1e-3, eps_reg=1e-2, q_mode="axis")
    assert abs(lmi_q.gamma_opt / ric_lon.gamma_opt - 1.0) < 0.02
    lmi_0 = synthesize_lmi(lon, 1.0)
    ric_0 = synthesize_riccati(lon, 1.0, q_reg=1e-9)
    assert abs(lmi_0.gamma_opt / ric_0.gamma_opt - 1.0) < 0.02


# ------------------------------------------------------------------ 3. achieved norm


def _check_bound(problem: FilterProblem, K: np.ndarray, gamma: float, sweep_points: int) -> None:
    err = problem.error_system(K)  # the unregularized error system, Eq. (44)-(45)
    assert err.spectral_abscissa < 0.0
    ham = hinf_norm(err.A_e, err.B_e, err.C_e)
    assert ham.norm <= gamma * (1.0 + 1e-3)
    assert ham.upper_bound <= gamma * (1.0 + 1e-3)  # certified: no imaginary Hamiltonian eig
    sw = sweep_norm(err.A_e, err.B_e, err.C_e, n_points=sweep_points)
    assert sw.norm <= gamma * (1.0 + 1e-3)
    assert sw.norm <= ham.upper_bound * (1.0 + 1e-9)  # a sweep is a lower bound
    assert sw.norm >= 0.99 * ham.norm  # and finds the same peak


@pytest.mark.parametrize("method", ["riccati", "lmi"])
def test_nominal_operating_gain_bounds_unregularized_error_system(af, lin, method: str) -> None:  # type: ignore[no-untyped-def]
    """Source: Eq. (47) checked by Hamiltonian bisection and a dense sweep (verify.py), not by
    the synthesis: ||T||inf <= gamma (1 + 1e-3) and A - K C stable, at 1.2 gamma*."""
    P = build_design(af, SynthConfig(uncertain_kind="none"), lin).problem
    r = synthesize(P, method)  # type: ignore[arg-type]
    assert math.isclose(r.gamma, 1.2 * r.gamma_opt, rel_tol=1e-12)
    _check_bound(P, r.K, r.gamma, 2000)


def test_gpc_operating_gain_bounds_unregularized_error_system(regenerated) -> None:  # type: ignore[no-untyped-def]
    """Source: as above, on the shipped gPC design (150 states, blockwise), Riccati route."""
    _, outcome = regenerated["gpc"]
    assert outcome.design.problem.n_states == 150
    _check_bound(outcome.design.problem, outcome.result.K, outcome.result.gamma, 400)


# ------------------------------------------------------------------ 5. shipped gains


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_regenerating_shipped_gains_reproduces_arrays(af, regenerated, name: str) -> None:  # type: ignore[no-untyped-def]
    """Source: the shipped files themselves (onboard/data), re-synthesized from the inputs their
    metadata records (extra["synth_config"], the airframe by its SHA-256).

    Tolerance 1e-9 relative to each array's largest entry: the pipeline is deterministic
    (LAPACK Schur, expm, fixed bisection), measured bitwise identical here; other BLAS builds
    change the last bits, amplified by the Riccati conditioning (residual ~1e-12). A flipped
    bisection decision would move gamma* by up to rel_tol = 1e-4 and is meant to fail."""
    shipped, outcome = regenerated[name]
    assert af.sha256 == shipped.meta.airframe_sha256
    got = outcome.gain
    for arr in ARRAY_NAMES:
        a, b = getattr(got, arr), getattr(shipped, arr)
        assert a.shape == b.shape, arr
        scale = float(np.abs(b).max()) if b.size else 1.0
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * max(scale, 1e-300), err_msg=arr)
    assert math.isclose(got.meta.gamma, shipped.meta.gamma, rel_tol=1e-9)
    assert math.isclose(got.meta.gamma_opt, shipped.meta.gamma_opt, rel_tol=1e-9)
    for key in ("method", "formulation", "uncertain_set", "basis_family", "order", "rate_hz",
                "block_size", "wind_state_indices"):  # fmt: skip
        assert getattr(got.meta, key) == getattr(shipped.meta, key), key


# ------------------------------------------------------------------ 6. gain file


def test_synthesized_gain_round_trips(tmp_path: Path, regenerated) -> None:  # type: ignore[no-untyped-def]
    """Source: the format definition (onboard/gain_file.py): what offline_synth writes is what
    onboard reads, bit for bit, with the synthesis evidence in the metadata."""
    _, outcome = regenerated["gpc"]
    path = tmp_path / "g.npz"
    written = write_gain_file(path, outcome.gain)
    back = read_gain_file(path, expect_airframe_sha256=outcome.gain.meta.airframe_sha256,
                          expect_rate_hz=50.0)  # fmt: skip
    for arr in ARRAY_NAMES:
        np.testing.assert_array_equal(getattr(back, arr), getattr(outcome.gain, arr), err_msg=arr)
    assert back.meta == written.meta
    assert back.meta.gamma == outcome.result.gamma and back.meta.method == "riccati"
    assert back.extra["hinf"]["hinf_norm_verified"] == outcome.result.hinf_norm_verified
    assert path.stat().st_size < 1_000_000  # the paper case is under 1 MB (issue #3 item 6)


def _rewrite(src: Path, dst: Path, *, arrays: dict | None = None, meta_bytes: bytes | None = None,
             meta: dict | None = None) -> None:
    with np.load(src, allow_pickle=False) as npz:
        members = {k: npz[k] for k in npz.files}
    if meta is not None:
        doc = json.loads(members[META_KEY].tobytes().decode())
        doc.update(meta)
        meta_bytes = json.dumps(doc).encode()
    if meta_bytes is not None:
        members[META_KEY] = np.frombuffer(meta_bytes, dtype=np.uint8)
    members.update(arrays or {})
    with dst.open("wb") as fh:
        np.savez_compressed(fh, **members)


BAD_FILES = {
    # case: (how the file is made from a good one, the error's fragment)
    "directory": (lambda good, bad: bad.mkdir(), "not a regular file"),
    "empty-zip": (lambda good, bad: bad.write_bytes(b"PK\x05\x06" + bytes(18)), "missing array 'meta_json'"),
    "meta-not-json": (lambda good, bad: _rewrite(good, bad, meta_bytes=b"{not json"),
                      "metadata is not valid UTF-8 JSON"),
    "meta-not-utf8": (lambda good, bad: _rewrite(good, bad, meta_bytes=b"\xff\xfe{}"),
                      "metadata is not valid UTF-8 JSON"),
    "meta-not-object": (lambda good, bad: _rewrite(good, bad, meta_bytes=b"[1, 2]"),
                        "metadata is not a JSON object"),
    "meta-wrong-dtype": (lambda good, bad: _rewrite(good, bad, arrays={META_KEY: np.zeros(3)}),
                         "must be a uint8 vector"),
    "schema-not-int": (lambda good, bad: _rewrite(good, bad, meta={"schema_version": "1"}),
                       "bad schema_version '1'"),
    "schema-zero": (lambda good, bad: _rewrite(good, bad, meta={"schema_version": 0}),
                    "bad schema_version 0"),
    "array-not-numeric": (lambda good, bad: _rewrite(good, bad, arrays={"norms": np.array(["a"])}),
                          "non-numeric dtype"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_gain_file_gives_its_error(tmp_path: Path, regenerated, case: str) -> None:  # type: ignore[no-untyped-def]
    """Source: onboard/gain_file.py's checks, the cases tests/onboard/test_gain_file.py does
    not already cover (missing, not a zip, truncated, flipped bytes, missing array, unknown
    schema, missing key, airframe/rate mismatch are there). One line naming the file."""
    good = tmp_path / "good.npz"
    write_gain_file(good, regenerated["nominal"][1].gain)
    bad = tmp_path / "bad.npz"
    make, fragment = BAD_FILES[case]
    make(good, bad)
    with pytest.raises(GainFileError) as info:
        read_gain_file(bad)
    msg = str(info.value)
    assert fragment in msg and str(bad) in msg and "\n" not in msg


def test_inconsistent_shapes_with_valid_checksum_is_refused(tmp_path: Path, regenerated) -> None:  # type: ignore[no-untyped-def]
    """Source: GainFile's shape checks apply to a file whose checksum is right (re-signed):
    a Z_map with a row too few is an inconsistent gain, reported as a one-line error."""
    from onboard.gain_file import arrays_sha256

    good = tmp_path / "good.npz"
    write_gain_file(good, regenerated["nominal"][1].gain)
    with np.load(good, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files if k != META_KEY}
    arrays["Z_map"] = arrays["Z_map"][:-1]
    bad = tmp_path / "bad.npz"
    _rewrite(good, bad, arrays={"Z_map": arrays["Z_map"]}, meta={"arrays_sha256": arrays_sha256(arrays)})
    with pytest.raises(GainFileError, match="Z_map") as info:
        read_gain_file(bad)
    assert str(bad) in str(info.value)


# ------------------------------------------------------------------ the synth command


def test_synth_cli_writes_a_gain_file_onboard_reads(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """Source: issue #3 item 8 -- the command prints gamma, method, status, time and size, and
    the file it writes is the one the runtime reads (the nominal gain: same as shipped)."""
    out = tmp_path / "n.npz"
    assert synth_main(["synth", "--nominal", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for word in ("gamma* =", "method riccati", "status feasible", "time", "bytes"):
        assert word in text
    g = read_gain_file(out)
    shipped = read_gain_file(SHIPPED["nominal"])
    np.testing.assert_allclose(g.Phi, shipped.Phi, rtol=0, atol=1e-9)  # |Phi| <= 1; as above
    assert f"{g.meta.gamma:.6g}" in text


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["synth", "--uncertain", "13,1"], "outside the 12x12"),
        (["synth", "--uncertain", "7-7"], "bad entry"),
        (["synth", "--uncertain-params", "CXa"], "sigma 0"),
        (["synth", "--nominal", "--gamma-factor", "0.5"], "gamma factor"),
        (["synth", "--nominal", "--order", "9"], "order must be"),
    ],
)
def test_synth_cli_bad_input_is_one_line_exit_2(tmp_path: Path, capsys, argv: list[str],
                                                fragment: str) -> None:  # type: ignore[no-untyped-def]
    """Source: the project's rule for bad input (one line on stderr, exit status 2)."""
    assert synth_main([*argv, "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "x.npz").exists()


def test_synth_cli_unwritable_output_is_one_line(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert synth_main(["synth", "--nominal", "--out", str(tmp_path / "no" / "dir" / "g.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a writable directory" in err and "\n" not in err


def test_config_from_metadata_round_trips() -> None:
    """Source: SynthConfig.to_dict (what the gain file records) and its inverse used above."""
    aug = dataclasses.replace(AugmentConfig(), state_output_weights={6: 0.5})
    cfg = SynthConfig(entries=((7, 7), (9, 7)), order=3, family="legendre", gamma_factor=1.5, augment=aug)
    back = config_from_metadata(json.loads(json.dumps(cfg.to_dict())))
    assert back.to_dict() == cfg.to_dict()
