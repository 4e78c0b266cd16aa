"""A reduced-order gain at the runtime (issue #19 item 4; onboard.gain_file schema 4, onboard.filter).

The reduced gains here are made by hand (numpy only, as onboard is): a stable Φ_r, random
Γ_u,r, Γ_y,r, a lift T with full column rank and S its pseudo-inverse (S T = I), Z_map = Z T.
Expected values: the recursion x_r⁺ = Φ_r x_r + Γ_u,r Δu + Γ_y,r Δy and the outputs Z_r x_r,
Σ_j⟨φ_j²⟩ Z_j Z_jᵀ of Eq. (42), (41c), (31c) written out in the test; the full-state
operations are x_r ← S op(T x_r) by their definition (onboard.filter's docstring).
"""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from onboard.errors import GainFileError
from onboard.filter import WindFilter, simulate
from onboard.gain_file import (
    GainFile,
    block_rigid_body_indices,
    read_gain_file,
    synthetic_gain,
    write_gain_file,
)

R = 7


def _reduced(rng: np.random.Generator) -> tuple[GainFile, GainFile]:
    """(full, reduced): a synthetic full gain whose first 9 measurements are states (so the
    innovations exist) and a hand-made order-R gain with its lift."""
    full = synthetic_gain(rng, n_xi=1, order=2, block_size=15, n_u=4, n_y=9)  # 45 states
    full = dataclasses.replace(full, meta=dataclasses.replace(
        full.meta, measurement_names=tuple(f"s{i}" for i in range(9))))  # fmt: skip
    n = full.n_states
    a = rng.standard_normal((R, R))
    phi = a * (0.95 / max(abs(np.linalg.eigvals(a))))
    lift = rng.standard_normal((n, R))
    project = np.asarray(np.linalg.pinv(lift), dtype=np.float64)
    hsv = np.sort(rng.uniform(0.0, 1.0, n))[::-1]
    hsv[R + 5 :] = 0.0
    meta = dataclasses.replace(full.meta, reduced={
        "order": R, "full_states": n, "hsv": hsv.tolist(), "bound": 2.0 * float(np.sum(hsv[R:])),
    })  # fmt: skip
    red = GainFile(
        Phi=phi, Gamma_u=rng.standard_normal((R, 4)) * 0.1, Gamma_y=rng.standard_normal((R, 9)) * 0.1,
        Z_map=full.Z_map @ lift, norms=full.norms, multi_indices=full.multi_indices,
        x_trim=full.x_trim, u_trim=full.u_trim, meta=meta, lift=lift, project=project,
    )  # fmt: skip
    return full, red


@pytest.fixture
def pair() -> tuple[GainFile, GainFile]:
    return _reduced(np.random.default_rng(19))


def test_step_equals_the_offline_simulation_of_the_reduced_system(pair: tuple[GainFile, GainFile]) -> None:
    _, red = pair
    rng = np.random.default_rng(1)
    du = rng.standard_normal((70, 4))
    dy = rng.standard_normal((70, 9))
    x = np.zeros(R)
    c = red.lift[:9]  # type: ignore[index]  # the measured states s0..s8 of block 0, lifted
    f = WindFilter(red)
    for k in range(70):
        nu = dy[k] - c @ x
        x = red.Phi @ x + red.Gamma_u @ du[k] + red.Gamma_y @ dy[k]
        est = f.step(du[k], dy[k])
        z = (red.Z_map @ x).reshape(red.n_p, 3)
        cov = sum(red.norms[j] * np.outer(z[j], z[j]) for j in range(1, red.n_p))
        np.testing.assert_allclose(est.wind_track_mps, z[0], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(est.cov_track_m2ps2, cov, rtol=1e-10, atol=1e-16)
        np.testing.assert_allclose(f.innovation, nu, rtol=1e-12, atol=1e-14)  # type: ignore[arg-type]
    np.testing.assert_allclose(simulate(red, du, dy)[-1], x, rtol=1e-12)
    g = WindFilter(red)  # step_ned and step_many (lifted) agree with step, heading 0
    means, covs = g.step_many(np.hstack([du, dy]))
    np.testing.assert_allclose(means[-1], z[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(covs[-1], cov, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(g.innovations[-1], nu, rtol=1e-9, atol=1e-12)  # type: ignore[index]


def test_full_state_operations_are_lifted_and_projected(pair: tuple[GainFile, GainFile]) -> None:
    full, red = pair
    t, s = red.lift, red.project
    assert t is not None and s is not None and red.n_states == full.n_states == 45
    f = WindFilter(red)
    x_full = np.random.default_rng(2).standard_normal(45)
    f.reset(x_full)
    np.testing.assert_allclose(f.state, t @ (s @ x_full), rtol=1e-12)
    xr = s @ x_full
    f.reset_rigid_body()
    keep = np.ones(45, dtype=bool)
    keep[block_rigid_body_indices(full.meta, full.n_p)] = False
    xr = s @ np.where(keep, t @ xr, 0.0)
    np.testing.assert_allclose(f.state, t @ xr, rtol=1e-10, atol=1e-12)
    idx = np.array([0, 4, 5])
    f.seed_states(idx, [1.0, -2.0, 0.5])
    lifted = t @ xr
    lifted[idx] = [1.0, -2.0, 0.5]
    np.testing.assert_allclose(f.state, t @ (s @ lifted), rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        f.reset(np.zeros(R))


def test_reduced_gain_round_trips_as_schema_4(tmp_path: Path, pair: tuple[GainFile, GainFile]) -> None:
    _, red = pair
    wrote = write_gain_file(tmp_path / "r.npz", red)
    got = read_gain_file(tmp_path / "r.npz")
    assert got.meta.schema_version == 4 and got.meta == wrote.meta and got.is_reduced
    for name, a in wrote.arrays().items():
        assert np.array_equal(getattr(got, name), a), name
    assert got.n_filter_states == R and got.n_states == 45


def test_old_schema_gains_still_read_and_full_gains_stay_version_3(tmp_path: Path) -> None:
    shipped = Path(str(resources.files("onboard").joinpath("data/mtd_gpc_va.npz")))
    g = read_gain_file(shipped)
    assert not g.is_reduced and g.meta.schema_version in (2, 3) and g.n_filter_states == g.n_states
    wrote = write_gain_file(tmp_path / "f.npz", g)
    with zipfile.ZipFile(tmp_path / "f.npz") as zf:
        doc = json.loads(np.lib.format.read_array(io.BytesIO(zf.read("meta_json.npy"))).tobytes())
        assert "reduced" not in doc and "lift.npy" not in zf.namelist()
    assert wrote.meta.schema_version == 3


def _rewrite(src: Path, dst: Path, *, meta: dict[str, object] | None = None,
             arrays: dict[str, np.ndarray] | None = None, drop: tuple[str, ...] = ()) -> None:  # fmt: skip
    """Copy a gain file changing members behind its checksums' back (a tampered file)."""
    with zipfile.ZipFile(src) as zf:
        members = {i.filename: zf.read(i.filename) for i in zf.infolist()}
    with zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as out:
        for name, data in members.items():
            key = name[:-4]
            if key in drop:
                continue
            if key == "meta_json" and meta is not None:
                doc = json.loads(np.lib.format.read_array(io.BytesIO(data)).tobytes())
                doc.update(meta)
                doc = {k: v for k, v in doc.items() if v is not None}  # None: the key removed
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8))
                data = buf.getvalue()
            if arrays is not None and key in arrays:
                buf = io.BytesIO()
                np.lib.format.write_array(buf, arrays[key])
                data = buf.getvalue()
            out.writestr(name, data)


def test_a_tampered_reduced_gain_is_refused(tmp_path: Path, pair: tuple[GainFile, GainFile]) -> None:
    _, red = pair
    good = tmp_path / "good.npz"
    wrote = write_gain_file(good, red)
    lift = np.array(wrote.lift)
    lift[3, 2] += 1e-3
    cases = {
        "lift.npz": ({"arrays": {"lift": lift}}, "bad checksum: arrays"),
        "meta.npz": ({"meta": {"reduced": {**wrote.meta.reduced, "bound": 0.0}}}, "reduced 'bound'"),
        "v3.npz": ({"meta": {"schema_version": 3}}, "needs schema_version 4"),
        "nolift.npz": ({"drop": ("lift",)}, "missing array 'lift'"),
        "empty.npz": ({"meta": {"reduced": {}}}, "reduced 'order', 'full_states' must be integers"),
        "noreduced.npz": ({"meta": {"reduced": None}}, "member 'lift' without the metadata key 'reduced'"),
        "shape.npz": ({"arrays": {"project": np.zeros((R + 1, 45))}}, "project must have shape"),
    }
    for name, (kw, msg) in cases.items():
        bad = tmp_path / name
        _rewrite(good, bad, **kw)  # type: ignore[arg-type]
        with pytest.raises(GainFileError) as exc:
            read_gain_file(bad)
        text = str(exc.value)
        assert "\n" not in text and msg in text, (name, text)
    with pytest.raises(GainFileError, match="too large"):
        read_gain_file(good, max_bytes=int(0.9 * sum(
            i.file_size for i in zipfile.ZipFile(good).infolist())))  # fmt: skip


def test_a_large_block_diagonal_phi_is_checked_block_by_block(tmp_path: Path) -> None:
    """Above 1500 states a Φ that is block diagonal after a permutation (a structured-route gain)
    is checked block by block: ρ(Φ) = max over the blocks (the eigenvalues of a block-diagonal
    matrix are its blocks'). One unstable 3 × 3 block among 534 is found."""
    from onboard.gain_format import _diagonal_blocks, _stability_problem

    rng = np.random.default_rng(4)
    gain = synthetic_gain(rng, n_xi=2, order=2, block_size=267)  # 1602 states
    n = gain.n_states
    perm = rng.permutation(n)
    phi = np.zeros((n, n))
    for k in range(0, n, 3):
        a = rng.standard_normal((3, 3))
        idx = perm[k : k + 3]
        phi[np.ix_(idx, idx)] = a * (0.9 / max(abs(np.linalg.eigvals(a))))
    blocks = _diagonal_blocks(phi)
    assert blocks is not None and len(blocks) == n // 3 and {b.size for b in blocks} == {3}
    assert _stability_problem(phi) is None
    bad = phi.copy()
    idx = perm[30:33]
    bad[np.ix_(idx, idx)] *= 1.2 / 0.9  # ρ of this block 1.2
    path = tmp_path / "big.npz"
    write_gain_file(path, dataclasses.replace(gain, Phi=bad))
    with pytest.raises(GainFileError, match=r"unstable: spectral radius 1\.2"):
        read_gain_file(path)
