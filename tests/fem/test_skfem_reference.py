"""The simulator against independent references from scikit-fem (P1 linear elasticity on the identical mesh).

scikit-fem assembles the stiffness with its own basis and quadrature (see ``skfem_oracle.py``); none of the
references below call the simulator's kernels. fem-anchors.md sec. 5.1 items 3-6 describe the cases.

1. Small-strain stiffness: for every material, the kernel forces at X + eps u are -eps K u with K the P1
   ``linear_elasticity(lambda, mu)`` stiffness.
2. Cantilever (20x2x2 cells, 1 m x 0.1 m x 0.1 m, E = 1e6 Pa, nu = 0, rho = 1000 kg/m^3, clamped at x = 0):
   the first bending frequency of the explicit dynamics equals the lumped-mass P1 eigenfrequency.
3. Rayleigh damping: mode 1 decays with zeta_1 = k_R omega_1 / 2, for "diagonal" and "green" damping.
4. Conservation on a free body: linear and angular momentum exact; energy error O(dt^2).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fem.generators import box_tet_mesh
from fem.materials import Corotated, HardeningCorotated, NeoHookeanExtrapolated, StableNeoHookean
from fem.model import ModelBuilder
from fem.solver import Solver

from .skfem_oracle import P1Reference

MATERIAL_TYPES = {
    "corotated": Corotated,
    "hardening_corotated": HardeningCorotated,
    "stable_neo_hookean": StableNeoHookean,
    "neo_hookean_extrapolated": NeoHookeanExtrapolated,
}


def make_material(name: str, youngs_modulus: float, poisson_ratio: float, density: float = 1000.0):
    return MATERIAL_TYPES[name](youngs_modulus=youngs_modulus, poisson_ratio=poisson_ratio, density=density)


def relative_error(actual: np.ndarray, expected: np.ndarray) -> float:
    return float(np.linalg.norm(actual - expected) / np.linalg.norm(expected))


# ---------------------------------------------------------------------------------------------------------
# 1. Small-strain stiffness of every material equals scikit-fem's P1 stiffness on the same mesh.
# ---------------------------------------------------------------------------------------------------------

STATIC_E, STATIC_NU = 1e5, 0.3
#: Central differences (f(X + eps u) - f(X - eps u)) / 2 cancel the quadratic term of the force, so the
#: remaining error is O(eps^2) plus the SVD floor (~2e-10 strain, see below) over eps.
CENTRAL_EPS = 1e-5
#: One-sided f(X + eps u) = -eps K u + O(eps^2). The quadratic term is largest for StableNeoHookean
#: (relative error 1.1e-5 at eps = 1e-6 on this mesh, 11 * eps), and below eps ~ 1e-7 the floor of Taichi's
#: float64 3x3 SVD dominates: U diag(sigma) V^T reproduces F only to ~2e-10 (ti.svd, 8 Jacobi sweeps),
#: i.e. a constant ~1.2e-7 N force error here. eps = 3e-7 keeps both below 1e-5 for all four materials.
ONE_SIDED_EPS = 3e-7


@pytest.fixture(scope="module")
def static_case(taichi_f64):
    """All four materials as four bodies of one arena (one kernel compile), on the same 4x3x2-cell box."""
    mesh = box_tet_mesh((4, 3, 2), (0.4, 0.3, 0.2))
    builder = ModelBuilder()
    for name in MATERIAL_TYPES:
        builder.add_body(mesh, make_material(name, STATIC_E, STATIC_NU), name=name)
    model = builder.finalize()
    solver = Solver(model, gravity=(0.0, 0.0, 0.0))
    state, control = model.state(), model.control()
    u = np.random.default_rng(20240611).uniform(-1.0, 1.0, size=(mesh.vertex_count, 3))
    rest = model.host_rest_positions
    displacement = np.tile(u, (len(MATERIAL_TYPES), 1))

    def forces_at(scale: float) -> np.ndarray:
        state.set(positions=rest + scale * displacement)
        return solver.forces(state, control)

    reference = P1Reference(mesh, STATIC_E, STATIC_NU)
    return {
        "mesh": mesh, "model": model, "u": u, "reference": reference, "ku": reference.stiffness_times(u),
        "rest": forces_at(0.0), "plus": forces_at(CENTRAL_EPS), "minus": forces_at(-CENTRAL_EPS),
        "one_sided": forces_at(ONE_SIDED_EPS),
    }


@pytest.mark.parametrize("material", list(MATERIAL_TYPES))
def test_small_strain_forces_match_skfem_linear_elasticity(static_case, material):
    model = static_case["model"]
    body = model.body_slice(model.body_index(material))
    ku = static_case["ku"]

    # The rest shape is stress free, so f(X) = 0 (up to round-off) and the comparisons below are not trivial.
    rest_force = np.abs(static_case["rest"][body]).max()
    assert rest_force < 1e-8 * ONE_SIDED_EPS * np.linalg.norm(ku)

    central = 0.5 * (static_case["plus"][body] - static_case["minus"][body])
    assert relative_error(central, -CENTRAL_EPS * ku) < 1e-6

    one_sided = static_case["one_sided"][body]
    assert np.linalg.norm(one_sided) > 0.5 * ONE_SIDED_EPS * np.linalg.norm(ku)
    assert relative_error(one_sided, -ONE_SIDED_EPS * ku) < 1e-5


def test_stiffness_reference_is_sound_and_discriminating(static_case):
    """The oracle itself: scikit-fem's Lame parameters are those of (E, nu), K annihilates the six rigid
    motions, and a nearby nu (0.25 instead of 0.3) moves K u by far more than the 1e-5 tolerance above."""
    mesh, u, ku = static_case["mesh"], static_case["u"], static_case["ku"]
    reference = static_case["reference"]
    assert reference.lam == pytest.approx(STATIC_E * STATIC_NU / ((1 + STATIC_NU) * (1 - 2 * STATIC_NU)))
    assert reference.mu == pytest.approx(STATIC_E / (2 * (1 + STATIC_NU)))
    for axis in np.eye(3):
        translation = np.broadcast_to(axis, mesh.vertices.shape)
        rotation = np.cross(axis, mesh.vertices)
        for rigid in (translation, rotation):
            assert np.linalg.norm(reference.stiffness_times(rigid)) < 1e-10 * np.linalg.norm(ku)
    other = P1Reference(mesh, STATIC_E, 0.25)
    assert relative_error(other.stiffness_times(u), ku) > 1e-2


# ---------------------------------------------------------------------------------------------------------
# 2./3. Cantilever: first bending frequency and Rayleigh damping ratio.
# ---------------------------------------------------------------------------------------------------------

BEAM_CELLS, BEAM_SIZE = (20, 2, 2), (1.0, 0.1, 0.1)
BEAM_E, BEAM_NU, BEAM_RHO = 1e6, 0.0, 1000.0
TIP_AMPLITUDE = 1e-3  # [m] initial tip displacement along the mode direction: strains ~1e-4, linear regime
TARGET_ZETA = 0.05
RECORD_STRIDE = 8  # substeps between samples (~350 samples per period)
UNDAMPED_PERIODS = 3.1  # record the undamped body over >= 3 periods
DAMPED_PERIODS = 0.55  # damped bodies: extrema at t = 0 and T_d / 2, then they are frozen


@pytest.fixture(scope="module")
def beam_modes():
    """scikit-fem lumped-mass modes of the clamped beam, with our lumped vertex masses."""
    mesh = box_tet_mesh(BEAM_CELLS, BEAM_SIZE)
    masses = mesh.vertex_masses(BEAM_RHO)
    clamped = np.flatnonzero(mesh.vertices[:, 0] == 0.0)
    tip = np.flatnonzero(mesh.vertices[:, 0] == BEAM_SIZE[0])
    omega, shapes = P1Reference(mesh, BEAM_E, BEAM_NU).clamped_modes(masses, clamped, count=2)
    # Mode direction: mean tip displacement of phi_1. The Kuhn mesh splits the two bending directions of the
    # square section (about 0.642 Hz along (0, 1, -1) and 0.733 Hz along (0, 1, 1)); phi_1 is the lower one.
    direction = shapes[0][tip].mean(axis=0)
    direction /= np.linalg.norm(direction)
    if direction[1] < 0.0:  # fix the eigenvector's arbitrary sign, so runs are reproducible
        direction = -direction
    phi = shapes[0] / (shapes[0][tip] @ direction).mean()  # unit mean tip displacement along `direction`
    return {"mesh": mesh, "masses": masses, "clamped": clamped, "tip": tip, "omega": omega, "phi": phi,
            "direction": direction}


def test_beam_reference_is_the_documented_first_bending_mode(beam_modes):
    omega = beam_modes["omega"]
    # fem-anchors 5.1 item 5: lumped-mass P1 on this mesh gives 0.6420 Hz (4 digits).
    assert omega[0] / (2 * math.pi) == pytest.approx(0.6420, abs=1e-4)
    # Well separated from the other bending direction, so exciting phi_1 gives one frequency.
    assert omega[1] / omega[0] > 1.1
    direction, phi, mesh = beam_modes["direction"], beam_modes["phi"], beam_modes["mesh"]
    assert abs(direction[0]) < 1e-9  # transverse: a bending mode
    assert np.abs(phi[beam_modes["clamped"]]).max() == 0.0
    assert (phi[beam_modes["tip"]] @ direction).mean() == pytest.approx(1.0)
    # Bending, not torsion: the displacement along the mode direction grows monotonically towards the tip.
    along = np.array([(phi[mesh.vertices[:, 0] == x] @ direction).mean() for x in np.unique(mesh.vertices[:, 0])])
    assert np.all(np.diff(along) > 0.0)


def sign_change_times(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Times where y changes sign, by linear interpolation between samples."""
    k = np.flatnonzero(y[:-1] * y[1:] < 0.0)
    return t[k] - y[k] * (t[k + 1] - t[k]) / (y[k + 1] - y[k])


def extrema(t: np.ndarray, y: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times and values of the extrema of y, located where the velocity v changes sign.

    Between samples k and k+1 the acceleration is taken constant, a = (v[k+1] - v[k]) / dt, so the
    extremum is at tau = -v[k] / a after t[k] with y = y[k] + v[k] tau + a tau^2 / 2.
    """
    k = np.flatnonzero(v[:-1] * v[1:] < 0.0)
    step = t[k + 1] - t[k]
    a = (v[k + 1] - v[k]) / step
    tau = -v[k] / a
    return t[k] + tau, y[k] + v[k] * tau + 0.5 * a * tau * tau


@pytest.fixture(scope="module")
def beam_run(taichi_f64, beam_modes):
    """Three beams in one arena, all started at X + TIP_AMPLITUDE * phi_1 at rest, gravity off:
    "undamped" (k_R = 0), and "diagonal" / "green" with k_R = 2 zeta / omega_1.

    Damping makes each substep's CG take ~15-30 iterations instead of 1, so the damped beams are pinned in
    place (frozen) after DAMPED_PERIODS; bodies are independent (block-diagonal solves), so that does not
    touch the undamped beam.
    """
    mesh, phi = beam_modes["mesh"], beam_modes["phi"]
    omega1 = beam_modes["omega"][0]
    k_r = 2.0 * TARGET_ZETA / omega1
    material = Corotated(youngs_modulus=BEAM_E, poisson_ratio=BEAM_NU, density=BEAM_RHO)
    builder = ModelBuilder()
    bodies = {"undamped": (0.0, "diagonal"), "diagonal": (k_r, "diagonal"), "green": (k_r, "green")}
    for name, (damping, damping_model) in bodies.items():
        builder.add_body(mesh, material, name=name, damping=damping, damping_model=damping_model,
                         positions=mesh.vertices + TIP_AMPLITUDE * phi)
    model = builder.finalize()
    solver = Solver(model, gravity=(0.0, 0.0, 0.0))
    state, control = model.state(), model.control()
    starts = {name: model.bodies[model.body_index(name)].vertex_start for name in bodies}
    control.pin(np.concatenate([starts[name] + beam_modes["clamped"] for name in bodies]))

    dt = 0.5 * model.cfl_dt
    period = 2.0 * math.pi / omega1
    total_steps = math.ceil(UNDAMPED_PERIODS * period / dt)
    damped_steps = math.ceil(DAMPED_PERIODS * period / dt)
    tip_rows = {name: starts[name] + beam_modes["tip"] for name in bodies}
    tip_rest = mesh.vertices[beam_modes["tip"]]
    direction = beam_modes["direction"]

    def sample():
        x, v = state.positions(), state.velocities()
        return {name: (float(((x[rows] - tip_rest) @ direction).mean()), float((v[rows] @ direction).mean()))
                for name, rows in tip_rows.items()}

    times, samples = [0.0], [sample()]
    for step in range(1, total_steps + 1):
        solver.step(state, state, control, dt)
        if step == damped_steps:
            control.pin(np.concatenate([starts[name] + np.arange(mesh.vertex_count)
                                        for name in ("diagonal", "green")]))
        if step % RECORD_STRIDE == 0:
            times.append(step * dt)
            samples.append(sample())
    times = np.array(times)
    trace = {}
    for name in bodies:
        # The damped beams' traces end where they were frozen.
        keep = times <= (times[-1] if name == "undamped" else damped_steps * dt)
        y = np.array([s[name][0] for s in samples])[keep]
        v = np.array([s[name][1] for s in samples])[keep]
        trace[name] = (times[keep], y, v)
    return {"model": model, "dt": dt, "k_r": k_r, "trace": trace, "omega1": omega1}


@pytest.mark.slow
def test_cantilever_first_bending_frequency_matches_skfem(beam_modes, beam_run):
    model = beam_run["model"]
    for name in ("undamped", "diagonal", "green"):
        body = model.body_slice(model.body_index(name))
        np.testing.assert_array_equal(model.host_mass[body], beam_modes["masses"])  # the oracle's M is ours
    t, y, v = beam_run["trace"]["undamped"]
    assert t[-1] >= 3.0 * 2.0 * math.pi / beam_run["omega1"]
    crossings = sign_change_times(t, y)
    assert len(crossings) >= 6
    # Zero crossings are half a period apart.
    frequency = 0.5 * (len(crossings) - 1) / (crossings[-1] - crossings[0])
    expected = beam_run["omega1"] / (2.0 * math.pi)
    # Time discretisation shifts a Verlet-type scheme's frequency by (omega dt)^2 / 24 ~ 1e-7 here, and the
    # 1e-3 m amplitude keeps geometric nonlinearity at ~1e-6, so 0.2% still leaves a wide margin.
    assert frequency == pytest.approx(expected, rel=2e-3)
    # Undamped and linear: the swing neither grows nor decays (no numerical damping).
    _, peaks = extrema(t, y, v)
    assert len(peaks) >= 5
    np.testing.assert_allclose(np.abs(peaks), TIP_AMPLITUDE, rtol=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("damping_model", ["diagonal", "green"])
def test_cantilever_damping_ratio_matches_rayleigh(beam_run, damping_model):
    """Released from rest, x(t) = A exp(-zeta omega t)(cos omega_d t + ...) has its extrema exactly
    T_d / 2 apart, and successive extrema (opposite signs) shrink by exp(-zeta omega T_d / 2): the log
    decrement over half a period is delta = pi zeta / sqrt(1 - zeta^2)."""
    omega1, k_r = beam_run["omega1"], beam_run["k_r"]
    expected_zeta = 0.5 * k_r * omega1
    assert expected_zeta == pytest.approx(TARGET_ZETA)
    t, y, v = beam_run["trace"][damping_model]
    peak_times, peaks = extrema(t, y, v)
    assert len(peaks) == 1  # the window ends shortly after the first swing back
    # The start is an extremum too (released at rest).
    assert y[0] == pytest.approx(TIP_AMPLITUDE, rel=1e-12) and v[0] == 0.0
    assert peaks[0] < 0.0  # underdamped: it swings through to the other side
    delta = math.log(y[0] / -peaks[0])
    zeta = delta / math.sqrt(math.pi**2 + delta**2)
    assert zeta == pytest.approx(expected_zeta, rel=1e-2)
    # The damped period: T_d / 2 = pi / (omega_1 sqrt(1 - zeta^2)).
    assert peak_times[0] == pytest.approx(math.pi / (omega1 * math.sqrt(1.0 - expected_zeta**2)), rel=2e-3)


# ---------------------------------------------------------------------------------------------------------
# 4. Conservation on a free body.
# ---------------------------------------------------------------------------------------------------------

CONSERVATION_MATERIALS = ("corotated", "stable_neo_hookean")
FREE_E, FREE_NU = 1e5, 0.3
FREE_STEPS = 200


def free_initial_conditions(rng: np.random.Generator, rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random deformation (~5% strain: affine plus quadratic) and a smooth random velocity
    (translation, a linear field with spin, a quadratic field).

    Smooth fields put the energy in the lowest modes; a per-vertex white-noise field would put most of it
    at the top of the spectrum, where omega dt ~ 1 at cfl 0.5 and the energy of any Verlet-type scheme
    oscillates by tens of percent.
    """
    centre = rest.mean(axis=0)
    r = rest - centre
    x = (centre + r @ (np.eye(3) + 0.05 * rng.standard_normal((3, 3))).T
         + 0.15 * (r * r) @ rng.standard_normal((3, 3)).T)
    v = 0.3 * (rng.standard_normal(3) + r @ (10.0 * rng.standard_normal((3, 3))).T
               + 30.0 * (r * r) @ rng.standard_normal((3, 3)).T)
    return x, v


@pytest.fixture(scope="module")
def free_runs(taichi_f64):
    """Corotated and StableNeoHookean cubes (3x3x3 cells, 0.3 m) in one arena, no pins, gravity or damping,
    run over the same duration with dt = 0.5 cfl_dt (FREE_STEPS substeps) and with dt / 2."""
    mesh = box_tet_mesh((3, 3, 3), (0.3, 0.3, 0.3))
    builder = ModelBuilder()
    for name in CONSERVATION_MATERIALS:
        builder.add_body(mesh, make_material(name, FREE_E, FREE_NU), name=name)
    model = builder.finalize()
    solver = Solver(model, gravity=(0.0, 0.0, 0.0), cfl=0.5)
    control = model.control()
    rng = np.random.default_rng(7)
    pairs = [free_initial_conditions(rng, mesh.vertices) for _ in CONSERVATION_MATERIALS]
    x0, v0 = np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])
    mass = model.host_mass

    def run(dt: float, steps: int):
        state = model.state()
        state.set(positions=x0, velocities=v0)
        history = {name: [] for name in CONSERVATION_MATERIALS}
        for step in range(steps + 1):
            if step:
                solver.step(state, state, control, dt)
            x, v = state.positions(), state.velocities()
            tet_energy = solver.tet_energies(state, control)
            force = solver.forces(state, control)
            for name in CONSERVATION_MATERIALS:
                i_body = model.body_index(name)
                body, info = model.body_slice(i_body), model.bodies[i_body]
                m = mass[body][:, None]
                history[name].append((
                    (m * v[body]).sum(axis=0),  # linear momentum
                    (m * np.cross(x[body], v[body])).sum(axis=0),  # angular momentum about the origin
                    0.5 * float((m * v[body] ** 2).sum()),  # kinetic energy
                    float(tet_energy[info.tet_start:info.tet_start + info.tet_count].sum()),  # elastic
                    float(((force[body] ** 2).sum(axis=1) / mass[body]).sum()),  # |f|^2_{M^-1}
                ))
        return {name: tuple(np.array(column) for column in zip(*rows)) for name, rows in history.items()}

    dt = 0.5 * model.cfl_dt
    assert solver.stable_dt(model.state(), control) == pytest.approx(dt)
    return {"model": model, "x0": x0, "v0": v0, "dt": dt,
            "coarse": run(dt, FREE_STEPS), "fine": run(0.5 * dt, 2 * FREE_STEPS)}


@pytest.mark.parametrize("material", CONSERVATION_MATERIALS)
def test_free_body_linear_momentum_is_exact(free_runs, material):
    model = free_runs["model"]
    body = model.body_slice(model.body_index(material))
    m, v0 = model.host_mass[body], free_runs["v0"][body]
    momentum = free_runs["coarse"][material][0]
    scale = np.linalg.norm(momentum[0]) + float((m * np.linalg.norm(v0, axis=1)).sum())
    assert np.linalg.norm(momentum[0]) > 1e-2 * scale  # a moving body, not a trivially zero momentum
    assert np.abs(momentum - momentum[0]).max() < 1e-12 * scale


@pytest.mark.parametrize("material", CONSERVATION_MATERIALS)
def test_free_body_energy_error_is_bounded_and_second_order(free_runs, material):
    """Undamped, the step is velocity Verlet whenever the force is linear (f(x_mid) = mean of the end
    forces), so no secular energy drift, but E = K + U oscillates by O((omega dt)^2). For linear forces
    the exact invariant is E* = K + U - dt^2/8 |f|^2_{M^-1}; at ~5% strain E* stays nearly constant."""
    results = {}
    for run, dt in (("coarse", free_runs["dt"]), ("fine", 0.5 * free_runs["dt"])):
        _, _, kinetic, elastic, force2 = free_runs[run][material]
        energy = kinetic + elastic
        e0 = energy[0]
        assert kinetic[0] > 0.1 * e0 and elastic[0] > 0.1 * e0  # both parts take part
        steps = np.arange(len(energy))
        trend = np.polyfit(steps / steps[-1], energy, 1)[0]  # secular change over the whole run
        shadow = energy - dt**2 / 8.0 * force2
        results[run] = {"max": np.abs(energy - e0).max() / e0, "trend": abs(trend) / e0,
                        "shadow": np.abs(shadow - shadow[0]).max() / shadow[0]}
    coarse, fine = results["coarse"], results["fine"]
    assert coarse["trend"] < 1e-2  # drift over the run at cfl 0.5: less than 1%
    assert coarse["shadow"] < 1e-2
    assert coarse["max"] < 2e-2  # the raw oscillation, about (omega dt)^2 / 8 of the lowest modes
    assert 3.0 < coarse["max"] / fine["max"] < 5.5  # second order in dt


@pytest.mark.parametrize("material", CONSERVATION_MATERIALS)
def test_free_body_angular_momentum_is_exact(free_runs, material):
    """Elastic and damping forces are torque-free at the positions they are evaluated at. The position update
    kicks with f(x^n) at x^n and drifts along v^{n+1/2}; the velocity update kicks with f(x^{n+1}) at
    x^{n+1}; so each part keeps sum m x cross v, and angular momentum is conserved to round-off (PhysBAM's
    midpoint velocity update drifts as O(dt^2): 7.6e-4 and 8.1e-4 of the scale at this dt, measured before
    the change)."""
    model = free_runs["model"]
    body = model.body_slice(model.body_index(material))
    x0, v0, m = free_runs["x0"][body], free_runs["v0"][body], model.host_mass[body]
    scale = float((m * np.linalg.norm(x0 - x0.mean(axis=0), axis=1) * np.linalg.norm(v0, axis=1)).sum())
    for run in ("coarse", "fine"):
        angular = free_runs[run][material][1]
        centre_term = np.cross((m[:, None] * x0).sum(axis=0) / m.sum(), free_runs[run][material][0][0])
        assert np.linalg.norm(angular[0] - centre_term) > 1e-2 * scale  # spinning about its centre
        drift = np.linalg.norm(angular - angular[0], axis=1).max() / scale
        # round-off only: the forces are torque-free to the SVD's accuracy (about 1e-10 relative in P)
        assert drift < 1e-9, f"{run}: angular momentum drift {drift:.2e} of the scale"
