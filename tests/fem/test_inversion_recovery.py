"""Irving, Teran, Fedkiw 2004: meshes flattened, collapsed to a point, scattered in a tiny box or mirrored
(all tets inverted) return to their rest shape (fem-anchors.md sec. 5.1 item 9).

Pass condition: no inverted tets and max |F^T F - I| < 1e-3 at the end (F^T F needs no rigid alignment).
No gravity, Green-strain-rate damping (it conserves angular momentum, so the recovered body is at rest).

The SVD-based corotated family recovers from all four. The smooth invariant-based models (stable neo-Hookean,
extrapolated neo-Hookean) recover from flattening and mirroring; a tet collapsed exactly to a point is a
critical point of every differentiable rotation-invariant energy (P(0) = R P(0) Q^T for all rotations
forces P(0) = 0), so those two cannot recover from (b), and are not asked to.
"""

import numpy as np
import pytest

from fem.generators import box_tet_mesh
from fem.materials import Corotated, HardeningCorotated, NeoHookeanExtrapolated, StableNeoHookean

MESH = box_tet_mesh((3, 3, 3), (1.0, 1.0, 1.0), name="cube")


def _starts(names):
    rng = np.random.default_rng(7)
    X = MESH.vertices
    c = X.mean(axis=0)
    cases = {
        "flattened": np.column_stack([X[:, 0], np.full(len(X), c[1]), X[:, 2]]),
        "point": np.broadcast_to(c, X.shape).copy(),
        "scattered": c + 0.01 * rng.uniform(-1.0, 1.0, X.shape),
        "mirrored": X * np.array([1.0, 1.0, -1.0]),
    }
    return {n: cases[n] for n in names}


def _recover(material, names, seconds):
    from fem.model import ModelBuilder
    from fem.solver import Solver

    starts = _starts(names)
    builder = ModelBuilder()
    for name in starts:
        builder.add_body(MESH, material, name=name, damping=0.3)
    model = builder.finalize()
    solver = Solver(model, gravity=(0.0, 0.0, 0.0))
    state, control = model.state(), model.control()
    state.set(positions=np.concatenate(list(starts.values())))
    for _ in range(int(seconds * 24)):
        solver.advance(state, control, 1.0 / 24.0)
    x = state.positions()
    results = {}
    for i, name in enumerate(starts):
        F = MESH.deformation_gradients(x[model.body_slice(i)])
        strain = np.abs(np.transpose(F, (0, 2, 1)) @ F - np.eye(3)).max()
        results[name] = (int((np.linalg.det(F) <= 0).sum()), float(strain))
    return results


def _assert_recovered(results):
    for name, (inverted, strain) in results.items():
        assert inverted == 0, f"{name}: {inverted} tets still inverted"
        assert strain < 1e-3, f"{name}: max |F^T F - I| = {strain:.2e}"


def test_start_states_are_degenerate():
    """The four start states really are flat, collapsed, tangled and fully inverted."""
    starts = _starts(["flattened", "point", "scattered", "mirrored"])
    det = {n: np.linalg.det(MESH.deformation_gradients(x)) for n, x in starts.items()}
    assert np.abs(det["flattened"]).max() < 1e-12 and np.abs(det["point"]).max() == 0.0
    assert np.abs(det["scattered"]).max() < 1e-3 and (det["scattered"] < 0).any()
    assert (det["mirrored"] < 0).all()


@pytest.mark.slow
@pytest.mark.parametrize("material", [
    Corotated(youngs_modulus=1e4, poisson_ratio=0.3),
    HardeningCorotated(youngs_modulus=1e4, poisson_ratio=0.3),
], ids=["corotated", "hardening"])
def test_corotated_family_recovers_from_everything(taichi_f64, material):
    _assert_recovered(_recover(material, ["flattened", "point", "scattered", "mirrored"], seconds=8.0))


@pytest.mark.slow
@pytest.mark.parametrize("material", [
    StableNeoHookean(youngs_modulus=1e4, poisson_ratio=0.3),
    NeoHookeanExtrapolated(youngs_modulus=1e4, poisson_ratio=0.3),
], ids=["stable_neo_hookean", "neo_hookean_extrapolated"])
def test_smooth_models_recover_from_flat_and_mirror(taichi_f64, material):
    _assert_recovered(_recover(material, ["flattened", "mirrored"], seconds=8.0))
