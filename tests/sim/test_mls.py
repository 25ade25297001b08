"""MLS node elasticity (metacut.sim.mls): rest shape, deformation gradient, energy and forces,
the XPBD sweep and the follower interpolation, against closed forms and the numpy reference
(tests/reference/mls_nodes.py; algorithms.md 4.2, 4.4 and tests 1-3, 13)."""

from __future__ import annotations

import numpy as np
import pytest

from metacut.sim.mls import kernels
from metacut.sim.mls.constraints import REGULARISE, symmetric_eigen3
from tests.reference import mls_nodes as ref

SPACING = 0.01  # m
DENSITY = 1000.0  # kg/m^3
MU, LAM, KV, KS = 1.0e4, 1.5e4, 8.0e3, 4.0e4  # Pa
LAW = (MU, LAM, KV, KS)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0.0 else -q


def cloud(count: int = 5, *, jitter: float = 0.2, seed: int = 1) -> ref.Nodes:
    """A jittered lattice of count^3 nodes, h = 2 s, 40 neighbour slots (up to 26 on the
    regular lattice, a few more where the jitter brings points in)."""
    X = ref.jittered_lattice(count, SPACING, jitter, seed)
    return ref.build_nodes(X, np.arange(X.shape[0], dtype=np.int64), 2.0 * SPACING, 40, SPACING**3)


def forces(nodes: ref.Nodes, x: np.ndarray, law=LAW) -> np.ndarray:
    out = np.zeros_like(x)
    kernels.node_forces(x, *nodes.geometry(), *law, out)
    return out


def energy(nodes: ref.Nodes, x: np.ndarray, law=LAW) -> float:
    return kernels.node_energy(x, *nodes.energy_geometry(), *law)


def gradients(nodes: ref.Nodes, x: np.ndarray) -> np.ndarray:
    out = np.zeros((nodes.node_points.shape[0], 3, 3))
    kernels.deformation_gradients(
        x, nodes.node_points, nodes.node_active, nodes.neighbors, nodes.shape, out
    )
    return out


# A stretched, sheared and rotated state with det F = 1.1, plus non-affine noise so that the
# stabilisation term is not zero.
def deformed(nodes: ref.Nodes, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    stretch = np.array([[1.1, 0.15, -0.05], [0.0, 0.95, 0.1], [0.05, 0.0, 1.0]])
    stretch *= (1.1 / np.linalg.det(stretch)) ** (1.0 / 3.0)
    G = random_rotation(rng) @ stretch
    return nodes.X @ G.T + 0.3 + 0.03 * SPACING * rng.normal(size=nodes.X.shape)


def test_symmetric_eigen3_matches_numpy():
    rng = np.random.default_rng(4)
    for _ in range(20):
        b = rng.normal(size=(3, 3))
        scale = np.diag([1.0, 1.0, 1e-5 if rng.random() < 0.3 else 1.0])  # some nearly singular
        a = scale @ b @ b.T @ scale
        work = a.copy()
        vectors = np.empty((3, 3))
        values = np.array(symmetric_eigen3(work, vectors))
        np.testing.assert_allclose(
            np.sort(values), np.linalg.eigvalsh(a), atol=1e-12 * np.abs(a).max()
        )
        np.testing.assert_allclose(
            vectors @ np.diag(values) @ vectors.T, a, atol=1e-12 * np.abs(a).max()
        )
        np.testing.assert_allclose(vectors.T @ vectors, np.eye(3), atol=1e-12)


def test_rest_shape_matches_numpy_reference():
    nodes = cloud()
    shape, self_shape, rest_gradient, weight, condition = ref.rest_shape(
        nodes.X, nodes.node_points, nodes.neighbors, nodes.support
    )
    scale = np.abs(shape).max()
    np.testing.assert_allclose(nodes.shape, shape, atol=1e-13 * scale)
    np.testing.assert_allclose(nodes.self_shape, self_shape, atol=1e-13 * scale)
    np.testing.assert_allclose(nodes.rest_gradient, rest_gradient, atol=1e-13)
    np.testing.assert_allclose(nodes.residual_weight, weight, rtol=1e-12)
    np.testing.assert_allclose(nodes.condition, condition, rtol=1e-10)
    # Well conditioned everywhere, so F0 is the identity and d_i = -sum_j d_j.
    assert nodes.condition.max() < 100.0
    np.testing.assert_allclose(
        nodes.rest_gradient, np.broadcast_to(np.eye(3), shape=rest_gradient.shape), atol=1e-13
    )
    np.testing.assert_allclose(nodes.self_shape, -nodes.shape.sum(axis=1), atol=1e-13 * scale)


def test_kernels_match_numpy_reference():
    nodes = cloud()
    x = deformed(nodes)
    g = nodes.geometry()
    expected_energy = ref.energy(x, *g[:2], g[3], g[4], g[6], g[7], g[8], *LAW)
    expected_forces = ref.forces(x, *g[:2], *g[3:], *LAW)
    assert energy(nodes, x) == pytest.approx(expected_energy, rel=1e-12)
    f = forces(nodes, x)
    np.testing.assert_allclose(f, expected_forces, atol=1e-12 * np.abs(expected_forces).max())
    for n in (0, 31, 124):
        np.testing.assert_allclose(
            gradients(nodes, x)[n],
            ref.gradient(x, nodes.node_points, nodes.neighbors, nodes.shape, n),
            atol=1e-13,
        )


def test_patch_test_affine_motion_gives_exact_gradient():
    # MLS with a linear basis reproduces any affine field: F = G at every node with a
    # non-degenerate moment matrix, boundary nodes included; the fit has no residual.
    nodes = cloud()
    rng = np.random.default_rng(2)
    G = random_rotation(rng) @ (np.eye(3) + 0.3 * rng.normal(size=(3, 3)))
    x = nodes.X @ G.T + np.array([0.4, -0.2, 0.1])
    F = gradients(nodes, x)
    assert np.abs(F - G).max() < 1e-10
    # Energy is then sum v (Psi(G) + kv/2 (det G - 1)^2): no stabilisation.
    E = 0.5 * (G.T @ G - np.eye(3))
    psi = MU * np.sum(E * E) + 0.5 * LAM * np.trace(E) ** 2 + 0.5 * KV * (np.linalg.det(G) - 1) ** 2
    assert energy(nodes, x) == pytest.approx(nodes.volumes.sum() * psi, rel=1e-10)


def test_rigid_motion_has_no_energy_and_no_force():
    nodes = cloud()
    R = random_rotation(np.random.default_rng(3))
    x = nodes.X @ R.T + np.array([1.0, 2.0, -0.5])
    # Scale: the force on a point of a node strained by 1 (v mu |d| ~ mu s^2).
    force_scale = MU * SPACING**2
    assert np.abs(forces(nodes, x)).max() < 1e-10 * force_scale
    assert energy(nodes, x) < 1e-20 * MU * nodes.volumes.sum()
    assert energy(nodes, nodes.X) < 1e-25 * MU * nodes.volumes.sum()


def test_forces_are_minus_the_energy_gradient():
    # Central differences of the total energy; catches a missing 1/2, a transposed cofactor
    # and a wrong stabilisation gradient (algorithms.md pitfalls 1-3). Truncation error is
    # O(eps^2) = 1e-12 relative, roundoff ~1e-16 U / (eps |f|) ~ 1e-8.
    nodes = cloud(4)
    x = deformed(nodes)
    f = forces(nodes, x)
    eps = 1e-6 * SPACING
    fd = np.zeros_like(x)
    for p in range(x.shape[0]):
        for a in range(3):
            x[p, a] += eps
            up = energy(nodes, x)
            x[p, a] -= 2.0 * eps
            down = energy(nodes, x)
            x[p, a] += eps
            fd[p, a] = -(up - down) / (2.0 * eps)
    assert np.abs(fd - f).max() / np.abs(f).max() < 1e-6
    # Every term contributes: each alone is a sizeable part of the force.
    for law in ((MU, LAM, 0.0, 0.0), (0.0, 0.0, KV, 0.0), (0.0, 0.0, 0.0, KS)):
        assert np.abs(forces(nodes, x, law)).max() > 0.01 * np.abs(f).max()


def test_forces_conserve_linear_and_angular_momentum():
    # Sum f = 0 (d_i = -sum_j d_j) and sum x x f = 0 (P F^T and cof(F) F^T are symmetric, and
    # the residual term is rotation invariant).
    nodes = cloud()
    x = deformed(nodes)
    f = forces(nodes, x)
    scale = np.abs(f).max()
    assert np.abs(f.sum(axis=0)).max() < 1e-12 * scale * x.shape[0]
    lever = np.abs(x - x.mean(axis=0)).max()
    assert np.abs(np.cross(x, f).sum(axis=0)).max() < 1e-11 * scale * lever * x.shape[0]


@pytest.mark.parametrize("flatness", [0.0, 1e-7])
def test_coplanar_neighbourhood_is_regularised_and_stress_free_at_rest(flatness):
    # A node whose neighbours lie in its plane z = 0 (exactly, or within 1e-7 s), one whose
    # neighbours lie on a line, one alone.
    rng = np.random.default_rng(5)
    offsets = rng.uniform(-1, 1, (12, 2)) * SPACING
    plane = np.column_stack([np.concatenate([[[0.0, 0.0]], offsets]), np.zeros(13)])
    plane[1:, 2] = flatness * SPACING * rng.uniform(-1, 1, 12)
    line = np.zeros((5, 3))
    line[:, 0] = np.linspace(-1, 1, 5) * SPACING
    line[:, 2] = 0.1
    X = np.concatenate([plane, line, [[0.0, 0.0, 1.0]]])
    node_points = np.array([0, 15, 18], dtype=np.int64)  # the plane's centre, the line's, alone
    neighbors = np.full((3, 16), -1, dtype=np.int64)
    neighbors[0, :12] = np.arange(1, 13)
    neighbors[1, :4] = [13, 14, 16, 17]
    nodes = ref.Nodes(
        X=X,
        node_points=node_points,
        node_active=np.ones(3, dtype=bool),
        neighbors=neighbors,
        support=np.full(3, 3.0 * SPACING),
        shape=np.zeros((3, 16, 3)),
        self_shape=np.zeros((3, 3)),
        rest_gradient=np.zeros((3, 3, 3)),
        residual_weight=np.zeros((3, 16)),
        condition=np.zeros(3),
        volumes=np.full(3, SPACING**3),
    )
    ref.update_shape(nodes, np.arange(3, dtype=np.int64))
    for array in (nodes.shape, nodes.self_shape, nodes.rest_gradient, nodes.residual_weight):
        assert np.all(np.isfinite(array))
    assert nodes.condition[0] > 1.0 / REGULARISE and nodes.condition[1] > 1.0 / REGULARISE
    assert nodes.condition[2] == np.inf and not nodes.shape[2].any()
    assert not nodes.residual_weight.any()  # no stabilisation on regularised nodes
    expected = ref.rest_shape(X, node_points, neighbors, nodes.support)
    np.testing.assert_allclose(nodes.shape, expected[0], atol=1e-9 * np.abs(expected[0]).max())
    # F0 projects onto the spanned directions: the plane, the line.
    np.testing.assert_allclose(nodes.rest_gradient[0], np.diag([1.0, 1.0, 0.0]), atol=1e-6)
    np.testing.assert_allclose(nodes.rest_gradient[1], np.diag([1.0, 0.0, 0.0]), atol=1e-9)
    # No stress at rest or after a rigid motion (no ghost force), stress under in-plane stretch.
    R = random_rotation(rng)
    force_scale = MU * SPACING**2
    for x in (X, X @ R.T + 0.2):
        assert np.abs(forces(nodes, x)).max() < 1e-9 * force_scale
        assert energy(nodes, x) < 1e-18 * MU * SPACING**3
    stretched = X * np.array([1.01, 1.0, 1.0])
    assert energy(nodes, stretched) > 1e-6 * MU * SPACING**3
    # The forces of regularised nodes are the energy's gradient too.
    x = X @ (np.eye(3) + 0.1 * rng.normal(size=(3, 3))).T + 0.02 * SPACING * rng.normal(
        size=X.shape
    )
    f = forces(nodes, x)
    eps = 1e-6 * SPACING
    fd = np.zeros_like(x)
    for p in range(x.shape[0]):
        for a in range(3):
            x[p, a] += eps
            up = energy(nodes, x)
            x[p, a] -= 2.0 * eps
            down = energy(nodes, x)
            x[p, a] += eps
            fd[p, a] = -(up - down) / (2.0 * eps)
    assert np.abs(fd - f).max() < 1e-6 * np.abs(f).max()
    # A follower off the plane, driven by the plane's node, keeps its rest offset.
    follower = np.array([[0.3, -0.2, 0.5]]) * SPACING
    for x in (X, X + 0.1):
        out = np.zeros((1, 3))
        kernels.interpolate(
            x,
            X,
            node_points,
            nodes.node_active,
            nodes.support,
            gradients(nodes, x),
            nodes.rest_gradient,
            follower,
            np.array([[0]], dtype=np.int64),
            out,
        )
        np.testing.assert_allclose(out, follower + (x - X)[0], atol=1e-15)


def test_a_cut_recomputes_only_the_listed_nodes_and_leaves_no_ghost_force():
    # Remove the neighbours on one side of a plane x = c from the nodes on the other side
    # (a through-cut), recompute those nodes only: the rest state stays force free
    # (algorithms.md test 13), and the others keep their shape bit for bit.
    nodes = cloud()
    before = nodes.shape.copy()
    X = nodes.X
    cut = X[:, 0].mean()
    left = X[nodes.node_points, 0] < cut
    neighbour_left = np.where(nodes.neighbors >= 0, X[nodes.neighbors, 0] < cut, left[:, None])
    crossing = (nodes.neighbors >= 0) & (neighbour_left != left[:, None])
    touched = np.flatnonzero(crossing.any(axis=1))
    assert 20 < touched.size < nodes.node_points.size
    nodes.neighbors[crossing] = -1
    f_stale = forces(nodes, X + 0.0)
    assert np.abs(f_stale).max() > 1e-3 * MU * SPACING**2  # stale A: ghost forces
    ref.update_shape(nodes, touched)
    untouched = np.setdiff1d(np.arange(nodes.node_points.size), touched)
    assert np.array_equal(nodes.shape[untouched], before[untouched])
    assert np.abs(forces(nodes, X)).max() < 1e-12 * MU * SPACING**2
    fresh = ref.rest_shape(X, nodes.node_points, nodes.neighbors, nodes.support)
    np.testing.assert_allclose(nodes.shape, fresh[0], atol=1e-13 * np.abs(fresh[0]).max())


def test_checkerboard_mode_is_resisted_only_by_the_stabilisation():
    # On a regular lattice a checkerboard field is even about every interior node, so its
    # F = I exactly: nodal integration alone has a zero-energy mode there.
    nodes = cloud(7, jitter=0.0)
    index = np.rint(nodes.X / SPACING).astype(int)
    sign = (-1.0) ** index.sum(axis=1)
    x = nodes.X + 0.01 * SPACING * sign[:, None] * np.array([1.0, 0.5, -0.3])
    interior = np.all((index >= 1) & (index <= 5), axis=1)
    inner = nodes._replace(node_active=interior)
    assert (nodes.neighbors[interior] >= 0).sum(axis=1).min() == 26
    assert np.abs(gradients(inner, x)[interior] - np.eye(3)).max() < 1e-12
    plain = energy(inner, x, (MU, LAM, KV, 0.0))
    stabilised = energy(inner, x, LAW)
    # The mode's residuals are about 0.02 s |a| for the 6 nearest neighbours, so the
    # stabilisation energy is about ks/2 V (0.02 |a|)^2 ~ 3e-4 ks V; nodal energy is roundoff.
    volume = inner.volumes[interior].sum()
    assert plain < 1e-20 * MU * volume
    assert stabilised > 1e-5 * KS * volume


def test_inactive_slots_are_skipped():
    nodes = cloud(4)
    x = deformed(nodes)
    full = forces(nodes, x)
    off = nodes._replace(node_active=nodes.node_active.copy(), shape=nodes.shape.copy())
    off.node_active[::3] = False
    off.shape[::3] = np.nan  # never read
    g = np.zeros((off.node_points.size, 3, 3))
    kernels.deformation_gradients(x, off.node_points, off.node_active, off.neighbors, off.shape, g)
    assert np.all(np.isfinite(g))
    on = nodes._replace(node_active=~off.node_active)
    assert energy(off, x) + energy(on, x) == pytest.approx(energy(nodes, x), rel=1e-12)
    np.testing.assert_allclose(
        forces(off, x) + forces(on, x), full, atol=1e-12 * np.abs(full).max()
    )


# --- XPBD ------------------------------------------------------------------------------------


def sweep(nodes, x, x_start, w, h, *, law=LAW, gamma=0.0, sweeps=1):
    """``sweeps`` Gauss-Seidel sweeps of one substep h (s), multipliers from 0."""
    multipliers = np.zeros((nodes.node_points.size, kernels.MULTIPLIER_COLUMNS))
    residual_multipliers = np.zeros((*nodes.neighbors.shape, 3))
    for _ in range(sweeps):
        kernels.solve_nodes(
            x,
            x_start,
            w,
            *nodes.geometry(),
            *law,
            gamma,
            1.0 / h**2,
            multipliers,
            residual_multipliers,
        )
    return multipliers, residual_multipliers


def test_solve_nodes_keeps_rest_and_rigid_states():
    nodes = cloud(4)
    w = np.full(nodes.X.shape[0], 1.0 / (DENSITY * SPACING**3))
    R = random_rotation(np.random.default_rng(6))
    for x0 in (nodes.X, nodes.X @ R.T + 0.1):
        x = x0.copy()
        sweep(nodes, x, x0, w, 1e-3, gamma=2.0, sweeps=3)
        assert np.abs(x - x0).max() < 1e-14


@pytest.mark.parametrize(
    "law", [LAW, (MU, LAM, 0.0, 0.0), (0.0, LAM, KV, 0.0), (0.0, 0.0, 0.0, KS)]
)
def test_converged_substep_is_implicit_euler_on_the_node_energy(law):
    # Sweeps to convergence solve M (x - x_pred) / h^2 = f(x) up to XPBD's linearisation
    # (gradients taken at the iterates, Macklin et al. 2016 eq. 9 drops that term): an error
    # first order in the strain, here 2e-4 (the residual springs are linear: exact).
    nodes = cloud(4, seed=3)
    rng = np.random.default_rng(0)
    w = np.full(nodes.X.shape[0], 1.0 / (DENSITY * SPACING**3))
    w[:3] = 0.0  # a few fixed points
    h = 1e-3
    x_start = nodes.X + 2e-4 * SPACING * rng.normal(size=nodes.X.shape)
    x_start[:3] = nodes.X[:3]
    x_pred = x_start + h * 5e-4 * rng.normal(size=nodes.X.shape) * (w[:, None] > 0)
    x = x_pred.copy()
    sweep(nodes, x, x_start, w, h, law=law, sweeps=400)
    free = w > 0
    inertia = (x - x_pred)[free] / (w[free, None] * h * h)
    f = forces(nodes, x, law)[free]
    tolerance = 1e-9 if law[:3] == (0.0, 0.0, 0.0) else 1e-3
    assert np.abs(inertia - f).max() < tolerance * np.abs(f).max()
    assert np.abs(x[~free] - x_pred[~free]).max() == 0.0


def test_solve_nodes_conserves_momentum_and_does_not_gain_energy():
    # A free block, perturbed, no gravity: XPBD keeps sum m v (every correction has
    # sum_j m_j dx_j = 0) and, like implicit Euler, loses energy; Rayleigh damping loses more.
    nodes = cloud(4, seed=7)
    mass = DENSITY * SPACING**3
    w = np.full(nodes.X.shape[0], 1.0 / mass)
    rng = np.random.default_rng(8)
    x0 = nodes.X + 0.05 * SPACING * rng.normal(size=nodes.X.shape)
    v0 = np.full_like(x0, 0.01)
    h, steps = 1e-3, 200
    totals = []
    for gamma in (0.0, 0.5):
        x, v = x0.copy(), v0.copy()
        e0 = energy(nodes, x) + 0.5 * mass * np.sum(v * v)
        for _ in range(steps):
            x_start = x.copy()
            x += h * v
            sweep(nodes, x, x_start, w, h, gamma=gamma, sweeps=2)
            v = (x - x_start) / h
            assert np.abs(v.sum(axis=0) - v0.sum(axis=0)).max() < 1e-10 * x.shape[0]
        totals.append((energy(nodes, x) + 0.5 * mass * np.sum(v * v)) / e0)
    drift = 0.5 * mass * np.sum(v0.mean(axis=0) ** 2) * x.shape[0] / e0  # kinetic of the drift
    assert totals[0] <= 1.0
    assert totals[1] < totals[0]
    assert totals[1] > drift  # the drift itself is not damped


# --- interpolation ---------------------------------------------------------------------------


def test_interpolate_is_exact_for_affine_motion_and_at_rest():
    nodes = cloud()
    rng = np.random.default_rng(9)
    followers = nodes.X.min(axis=0) + rng.random((40, 3)) * np.ptp(nodes.X, axis=0)
    tree_nodes = ref.neighbor_slots(
        np.concatenate([nodes.X, followers]),
        np.arange(nodes.X.shape[0], nodes.X.shape[0] + 40),
        np.full(40, 2.0 * SPACING),
        64,
    )
    follower_nodes = np.where(tree_nodes < nodes.X.shape[0], tree_nodes, -1)
    G = random_rotation(rng) @ (np.eye(3) + 0.2 * rng.normal(size=(3, 3)))
    t = np.array([0.1, 0.2, -0.3])
    for x, expected in ((nodes.X, followers), (nodes.X @ G.T + t, followers @ G.T + t)):
        out = np.zeros_like(followers)
        kernels.interpolate(
            x,
            nodes.X,
            nodes.node_points,
            nodes.node_active,
            nodes.support,
            gradients(nodes, x),
            nodes.rest_gradient,
            followers,
            follower_nodes,
            out,
        )
        assert np.abs(out - expected).max() < 1e-12


def test_interpolate_outside_the_supports_and_without_nodes():
    nodes = cloud(3)
    x = nodes.X + 0.001
    followers = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])
    follower_nodes = np.array([[0, 5, -1], [-1, -1, -1]], dtype=np.int64)
    out = np.full((2, 3), 7.0)
    kernels.interpolate(
        x,
        nodes.X,
        nodes.node_points,
        nodes.node_active,
        nodes.support,
        gradients(nodes, x),
        nodes.rest_gradient,
        followers,
        follower_nodes,
        out,
    )
    # Far outside every support: equal weights over the listed nodes (a translation here).
    np.testing.assert_allclose(out[0], followers[0] + 0.001, atol=1e-12)
    assert np.array_equal(out[1], [7.0, 7.0, 7.0])  # no node: left as it was
