"""Finite-element reference for the small-load static sag of an organ (test-only).

The sphere model's Young's modulus should mean Young's modulus: at small load an organ's sag must
match a linear-elastic finite-element solution of the same surface, E, ν, density and clamp (the
acceptance bound is about 20 % relative L2 over the surface vertices). This module computes that
reference with well-kept packages, used only by the tests:

* meshing: TetGen through the ``tetgen`` wheel (the pyvista project's wrapper; wrapper MIT,
  TetGen itself AGPL-3.0 or commercial). With ``keep_surface=True`` (switch ``Y``) TetGen does
  not touch the input surface, so the boundary nodes are exactly the surface vertices.
* solving: scikit-fem (BSD-3-Clause) for the elements, quadrature and degree-of-freedom maps of
  quadratic (P2, default) or linear (P1) vector tetrahedra; the element stiffness matrices are
  formed in one vectorised ``einsum`` per chunk (identical to ``skfem.models.elasticity``'s
  ``linear_elasticity`` form, about 6x faster) and the clamped system is solved with SciPy's
  SuperLU.

Example, the sag of the SOFA liver clamped along its top (the surface is loaded in metres)::

    import numpy as np
    from metacut.io.surface_mesh import load_surface_mesh
    from tests.reference.fe_sag import relative_l2, static_sag, tetrahedralize

    surface = load_surface_mesh("../shared/data/sofa/liver-smoothUV.obj", scale=0.03)
    points, tets, ids = tetrahedralize(surface.vertices, surface.faces, target_edge=0.012)
    y_top = surface.vertices[:, 1].max()
    u = static_sag(
        points, tets, youngs_modulus=5e3, poisson_ratio=0.45, density=1060.0,
        fixed=lambda x: x[:, 1] >= y_top - 0.015,      # clamp: within 1.5 cm of the top
    )
    sag = u[ids]                                         # (V, 3) m, at the surface vertices
    error = relative_l2(model_sag, sag)   # model_sag: (V, 3) m from the sphere model

(``fixed`` may also be an (N,) boolean mask over ``points``; an axis-aligned box region is
``lambda x: np.all((x >= lo) & (x <= hi), axis=1)``.)

Measured on a 2-core machine for that example (403 of the 2194 surface vertices clamped; the
liver's one fold of 3 triangles repaired, 10 vertices moved by at most 0.99 mm): 3756 nodes,
16387 tets (78k P2 unknowns); meshing 0.7 s, P2 solve 35 s (1.4 GB peak), P1 solve 0.9 s.
Surface sag |u|: max 80.7 mm, RMS 32.2 mm (max downward 53.1 mm; the rest is the liver
swinging about its off-centre clamp). P2 at target_edge 8 mm (142k unknowns, 6 min, 5 GB)
differs by 1.1 % relative L2; P1 on the same 12 mm mesh by 5.9 %, P1 at 8 mm by 4.4 %. Being
linear, the field scales with ρ g / E: an 80 mm sag of a 19 cm organ is far from small strain,
so compare a model with it at reduced gravity (or scale the model's small-load sag).
"""

from __future__ import annotations

import contextlib
import os
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

__all__ = [
    "assemble_elasticity",
    "cantilever_tip_deflection",
    "relative_l2",
    "remove_rigid",
    "repair_self_intersections",
    "self_intersections",
    "static_responses",
    "static_sag",
    "tetrahedralize",
]

FixedSpec = np.ndarray | Callable[[np.ndarray], np.ndarray]
"""Clamp: an (N,) boolean mask over the mesh nodes, or a function (M, 3) m -> (M,) bool."""

Traction = tuple[Callable[[np.ndarray], np.ndarray], np.ndarray]
"""``(patch, force)``: a uniform traction of total force (3,) N on the boundary triangles whose
corners satisfy ``patch`` ((M, 3) m -> (M,) bool)."""

_CHUNK = 4096
"""Elements per assembly chunk (bounds the basis-gradient arrays to some tens of MB)."""


# --------------------------------------------------------------------------------------------
# Meshing
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """Send what C code writes to file descriptor 1 to stderr instead.

    The ``tetgen`` wrapper prints "parsing switches" and "success" whatever TetGen's quiet switch
    says, which would corrupt the one JSON object a ``bench/*.py --json`` prints."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def tetrahedralize(
    surface_vertices: np.ndarray,
    surface_faces: np.ndarray,
    *,
    target_edge: float,
    keep_surface: bool = True,
    radius_edge_ratio: float = 1.5,
    repair: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tetrahedral mesh of a closed, outward-oriented triangle surface (TetGen).

    Args:
        surface_vertices: (V, 3) float64 vertex positions, m.
        surface_faces: (F, 3) int vertex indices of a closed manifold surface.
        target_edge: wanted interior edge length, m; TetGen bounds each tetrahedron's volume by
            that of the regular tetrahedron of this edge, ``target_edge**3 / (6 √2)``.
        keep_surface: True (switch ``Y``): the surface triangulation is kept as given, so the
            boundary nodes are exactly the surface vertices (give a surface whose edges are not
            much longer than ``target_edge``). False: TetGen may split surface triangles too
            (needed for coarse surfaces such as a 12-triangle box); the surface vertices are
            still nodes, but the boundary has more nodes than them.
        radius_edge_ratio: TetGen's quality bound (switch ``q``); near a kept surface with poor
            triangles TetGen meets it where it can.
        repair: TetGen refuses self-intersecting surfaces. When True, the vertices of
            intersecting triangles are moved by Laplacian smoothing, a few at a time, until no
            surface edge crosses a triangle (the SOFA liver has one small fold: 10 vertices
            move by at most 1.0 mm); a ``UserWarning`` says how many moved and how far, and
            those nodes of ``points`` differ from the input accordingly. When False such a
            surface raises ``ValueError``.

    Returns:
        points: (N, 3) float64 node positions, m; the first V rows are the (possibly repaired)
            surface vertices in their input order.
        tets: (T, 4) int64 node indices, positively oriented.
        surface_vertex_ids: (V,) int64, ``points[surface_vertex_ids[i]]`` is surface vertex i.
    """
    import tetgen

    vertices = np.ascontiguousarray(surface_vertices, dtype=np.float64)
    faces = np.ascontiguousarray(surface_faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError("expected (V, 3) vertices and (F, 3) faces")
    if not target_edge > 0:
        raise ValueError(f"target_edge must be positive, got {target_edge}")
    crossing_edges, _ = self_intersections(vertices, faces)
    if len(crossing_edges):
        if not repair:
            raise ValueError(
                f"the surface intersects itself ({len(crossing_edges)} edge-face crossings)"
            )
        repaired = repair_self_intersections(vertices, faces)
        moved = np.linalg.norm(repaired - vertices, axis=1)
        warnings.warn(
            f"surface self-intersections repaired: {np.count_nonzero(moved)} vertices moved by "
            f"at most {moved.max() * 1e3:.3g} mm",
            UserWarning,
            stacklevel=2,
        )
        vertices = repaired
    max_volume = target_edge**3 / (6.0 * np.sqrt(2.0))
    switches = f"pq{radius_edge_ratio:g}a{max_volume:.6e}{'Y' if keep_surface else ''}Q"
    mesher = tetgen.TetGen(vertices, faces.astype(np.int32))
    with _stdout_to_stderr():
        nodes, elements, *_ = mesher.tetrahedralize(switches=switches)
    points = np.asarray(nodes, dtype=np.float64)
    tets = np.asarray(elements, dtype=np.int64)
    tets = _orient_positive(points, tets)
    v_count = len(vertices)
    if len(points) >= v_count and np.array_equal(points[:v_count], vertices):
        ids = np.arange(v_count, dtype=np.int64)
    else:  # TetGen merged or reordered input points: find them by position
        distance, ids = cKDTree(points).query(vertices)
        if distance.max() > 1e-9 * max(np.ptp(vertices, axis=0).max(), 1e-300):
            raise RuntimeError("TetGen dropped surface vertices (duplicate input vertices?)")
        ids = ids.astype(np.int64)
    return points, tets, ids


def self_intersections(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Surface edges that cross a triangle they do not belong to.

    Args:
        vertices: (V, 3) float64, m.
        faces: (F, 3) int.

    Returns:
        edges: (K, 2) int64 vertex pairs of crossing edges.
        crossed: (K,) int64 index of the face each edge crosses.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    e = np.unique(np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    face_centre = v[f].mean(axis=1)
    face_radius = np.linalg.norm(v[f] - face_centre[:, None], axis=2).max(axis=1)
    edge_centre = v[e].mean(axis=1)
    edge_radius = 0.5 * np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    near = cKDTree(face_centre).query_ball_point(edge_centre, face_radius.max() + edge_radius.max())
    ei = np.repeat(np.arange(len(e)), [len(n) for n in near])
    fi = np.concatenate([np.asarray(n, dtype=np.int64) for n in near])
    keep = np.linalg.norm(edge_centre[ei] - face_centre[fi], axis=1) <= (
        face_radius[fi] + edge_radius[ei]
    )
    ei, fi = ei[keep], fi[keep]
    incident = (f[fi] == e[ei, :1]).any(axis=1) | (f[fi] == e[ei, 1:]).any(axis=1)
    ei, fi = ei[~incident], fi[~incident]
    # Möller–Trumbore segment-triangle test, all candidate pairs at once.
    origin = v[e[ei, 0]]
    direction = v[e[ei, 1]] - origin
    a, b, c = v[f[fi, 0]], v[f[fi, 1]], v[f[fi, 2]]
    e1, e2 = b - a, c - a
    h = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, h)
    valid = np.abs(det) > 1e-300
    inv = np.zeros_like(det)
    inv[valid] = 1.0 / det[valid]
    s = origin - a
    u = inv * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    w = inv * np.einsum("ij,ij->i", direction, q)
    t = inv * np.einsum("ij,ij->i", e2, q)
    hit = valid & (u >= 0) & (w >= 0) & (u + w <= 1) & (t >= 0) & (t <= 1)
    return e[ei[hit]], fi[hit]


def repair_self_intersections(
    vertices: np.ndarray, faces: np.ndarray, *, max_steps: int = 100
) -> np.ndarray:
    """Move the vertices of intersecting triangles toward their 1-ring mean until none cross.

    Each step moves only the vertices of the edges and faces that ``self_intersections``
    reports, halfway to the mean of their neighbours.

    Args:
        vertices: (V, 3) float64, m.
        faces: (F, 3) int.
        max_steps: give up (``ValueError``) after this many smoothing steps.

    Returns:
        (V, 3) float64 repaired vertex positions, m.
    """
    v = np.array(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = len(v)
    e = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    adjacency = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adjacency = ((adjacency + adjacency.T) > 0).astype(np.float64)
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    for _ in range(max_steps):
        edges, crossed = self_intersections(v, f)
        if len(edges) == 0:
            return v
        involved = np.unique(np.concatenate([edges.ravel(), f[crossed].ravel()]))
        mean = (adjacency @ v)[involved] / degree[involved, None]
        v[involved] = 0.5 * (v[involved] + mean)
    raise ValueError(f"self-intersections remain after {max_steps} smoothing steps")


def _orient_positive(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(T, 4) tets with positive signed volume (two nodes swapped where negative)."""
    volume = _signed_volumes(points, tets)
    if np.any(volume == 0.0):
        raise ValueError(f"{np.count_nonzero(volume == 0.0)} tetrahedra have zero volume")
    tets = tets.copy()
    flip = volume < 0
    tets[flip, 2], tets[flip, 3] = tets[flip, 3], tets[flip, 2].copy()
    return tets


def _signed_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(T,) signed volumes, m³, of (T, 4) tets over (N, 3) points."""
    p = points[tets]
    return (
        np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
        / 6.0
    )


# --------------------------------------------------------------------------------------------
# Linear elasticity
# --------------------------------------------------------------------------------------------


def static_sag(
    points: np.ndarray,
    tets: np.ndarray,
    *,
    youngs_modulus: float,
    poisson_ratio: float,
    density: float,
    gravity: tuple[float, float, float] | np.ndarray = (0.0, -9.81, 0.0),
    fixed: FixedSpec,
    order: int = 2,
    traction: Traction | None = None,
) -> np.ndarray:
    """Linear-elastic static displacement under gravity (and a surface traction) with a clamped
    region.

    Solves ``-div σ(u) = ρ g`` with ``σ = λ tr(ε) I + 2 μ ε``, ``ε = (∇u + ∇uᵀ)/2``, u = 0 on
    the clamped nodes, ``σ n = t`` on the loaded patch and traction-free elsewhere (small
    strain, small load: the answer scales linearly with the load / E).

    Args:
        points: (N, 3) float64 node positions, m.
        tets: (T, 4) int node indices (either orientation).
        youngs_modulus: E, Pa.
        poisson_ratio: ν, in (-1, 0.5).
        density: ρ, kg/m³.
        gravity: (3,) acceleration, m/s².
        fixed: clamp. An (N,) boolean mask over ``points`` (P2: an edge's midpoint is clamped
            when both its ends are), or a function of (M, 3) positions, m, returning (M,) bool,
            evaluated at every degree-of-freedom location (nodes and, for P2, edge midpoints).
        order: 2 for quadratic tetrahedra (10 nodes; default, free of the locking of P1 at
            ν near 1/2 and in bending), 1 for linear tetrahedra.
        traction: ``(patch, force)``: a uniform traction of total ``force`` (3,) N on the
            boundary triangles whose three corners satisfy ``patch`` ((M, 3) m -> (M,) bool),
            i.e. ``t = force / area`` over them.

    Returns:
        (N, 3) float64 displacement at the mesh nodes, m (for P2 the vertex values).
    """
    return static_responses(
        points,
        tets,
        youngs_modulus=youngs_modulus,
        poisson_ratio=poisson_ratio,
        density=density,
        fixed=fixed,
        order=order,
        cases=[(gravity, traction)],
    )[0]


def static_responses(
    points: np.ndarray,
    tets: np.ndarray,
    *,
    youngs_modulus: float,
    poisson_ratio: float,
    density: float,
    fixed: FixedSpec,
    order: int = 2,
    cases: Sequence[tuple[tuple[float, float, float] | np.ndarray, Traction | None]],
) -> list[np.ndarray]:
    """:func:`static_sag` for several load cases ``(gravity, traction)`` on one clamped mesh,
    with one factorisation of the stiffness matrix (the P2 solve's main cost)."""
    from skfem import ElementTetP1, ElementTetP2, ElementVector, MeshTet
    from skfem.assembly import Dofs

    points = np.ascontiguousarray(points, dtype=np.float64)
    tets = _orient_positive(points, np.asarray(tets, dtype=np.int64))
    if not -1.0 < poisson_ratio < 0.5:
        raise ValueError(f"poisson_ratio must lie in (-1, 0.5), got {poisson_ratio}")
    if not youngs_modulus > 0:
        raise ValueError(f"youngs_modulus must be positive, got {youngs_modulus}")
    if order not in (1, 2):
        raise ValueError(f"order must be 1 or 2, got {order}")
    lam = youngs_modulus * poisson_ratio / ((1.0 + poisson_ratio) * (1.0 - 2.0 * poisson_ratio))
    mu = youngs_modulus / (2.0 * (1.0 + poisson_ratio))

    mesh = MeshTet(points.T.copy(), tets.T.copy())
    element = ElementVector(ElementTetP2() if order == 2 else ElementTetP1())
    dofs = Dofs(mesh, element)
    n_dof = dofs.N

    # Degree-of-freedom locations and the clamp.
    nodal = dofs.nodal_dofs  # (3, N): dof of component c at node i
    fixed_dofs = [nodal[:, _fixed_nodes(fixed, points)].ravel()]
    if order == 2:
        edges = mesh.edges  # (2, E)
        edge_dofs = dofs.edge_dofs  # (3, E)
        if callable(fixed):
            on_edge = _fixed_at(fixed, 0.5 * (points[edges[0]] + points[edges[1]]))
        else:
            mask = _fixed_nodes(fixed, points)
            on_edge = mask[edges[0]] & mask[edges[1]]
        fixed_dofs.append(edge_dofs[:, on_edge].ravel())
    clamped = np.unique(np.concatenate(fixed_dofs))
    if len(clamped) == 0:
        raise ValueError("no node is clamped: the problem has rigid-body modes")

    stiffness, unit_loads = assemble_elasticity(
        mesh, element, dofs, lame_lambda=lam, lame_mu=mu, body_force=density * np.eye(3)
    )
    free = np.setdiff1d(np.arange(n_dof), clamped)
    system = stiffness[free][:, free].tocsc()
    # SuperLU in symmetric mode (minimum degree on A + Aᵀ, diagonal pivots): the matrix is
    # symmetric positive definite, and this ordering fills about a quarter less than COLAMD.
    factor = spla.splu(
        system,
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )
    answers = []
    for gravity, traction in cases:
        load = unit_loads @ np.asarray(gravity, dtype=np.float64).reshape(3)
        if traction is not None:
            load = load + _traction_load(mesh, element, dofs, *traction)
        u = np.zeros(n_dof)
        u[free] = factor.solve(load[free])
        if not np.all(np.isfinite(u)):
            raise RuntimeError("the clamped stiffness matrix is singular (is the clamp enough?)")
        answers.append(u[nodal].T.copy())
    return answers


def _traction_load(mesh, element, dofs, patch, force) -> np.ndarray:
    """(D,) N: the load vector of a uniform traction of total ``force`` (3,) N on the boundary
    facets whose corners all satisfy ``patch``."""
    from skfem import FacetBasis, LinearForm
    from skfem.helpers import dot

    boundary = mesh.boundary_facets()
    corners = mesh.p[:, mesh.facets[:, boundary]]  # (3, 3 corners, B)
    inside = np.ones(len(boundary), dtype=bool)
    for corner in range(3):
        inside &= _fixed_at(patch, corners[:, corner, :].T)
    loaded = boundary[inside]
    if len(loaded) == 0:
        raise ValueError("no boundary triangle lies in the traction patch")
    basis = FacetBasis(mesh, element, facets=loaded, dofs=dofs, intorder=2)
    area = float(np.sum(basis.dx))
    density = np.asarray(force, dtype=np.float64).reshape(3) / area

    @LinearForm
    def surface_load(v, w):
        return dot(density[:, None, None] * np.ones_like(v[0]), v)

    return surface_load.assemble(basis)


def assemble_elasticity(
    mesh,
    element,
    dofs,
    *,
    lame_lambda: float,
    lame_mu: float,
    body_force: np.ndarray,
) -> tuple[sp.csr_matrix, np.ndarray]:
    """Stiffness matrix and body-force load of linear elasticity on a scikit-fem tet mesh.

    The same bilinear form as ``skfem.models.elasticity.linear_elasticity`` (``σ(u) : ε(v)``),
    formed chunk by chunk with one ``einsum`` instead of one call per basis-function pair.
    Quadrature of degree 2 integrates both the P2 stiffness (products of linear gradients) and
    the P2 load exactly (and P1 a fortiori).

    Args:
        mesh: ``skfem.MeshTet`` with T elements.
        element: ``skfem.ElementVector`` of ``ElementTetP1`` or ``ElementTetP2``.
        dofs: ``skfem.assembly.Dofs(mesh, element)``, D degrees of freedom.
        lame_lambda: λ, Pa.
        lame_mu: μ (shear modulus), Pa.
        body_force: (3,) force per volume, N/m³ (ρ g), or (3, K) for K load cases at once.

    Returns:
        stiffness: (D, D) CSR, N/m.
        load: (D,) float64, N, or (D, K).
    """
    from skfem.assembly import CellBasis

    body_force = np.asarray(body_force, dtype=np.float64)
    forces = body_force.reshape(3, -1)
    n_dof = dofs.N
    rows, cols, values = [], [], []
    load = np.zeros((n_dof, forces.shape[1]))
    n_elements = mesh.t.shape[1]
    for start in range(0, n_elements, _CHUNK):
        elements = np.arange(start, min(start + _CHUNK, n_elements))
        basis = CellBasis(
            mesh, element, intorder=2, elements=elements, dofs=dofs, disable_doflocs=True
        )
        grad = np.stack([basis.basis[j][0].grad for j in range(basis.Nbfun)])  # (B,3,3,t,q)
        value = np.stack([np.asarray(basis.basis[j][0]) for j in range(basis.Nbfun)])  # (B,3,t,q)
        strain = 0.5 * (grad + grad.transpose(0, 2, 1, 3, 4))
        trace = np.einsum("iaatq->itq", strain)
        dx = basis.dx  # (t, q) quadrature weight × |det J|, m³
        ke = 2.0 * lame_mu * np.einsum("iabtq,jabtq,tq->ijt", strain, strain, dx, optimize=True)
        ke += lame_lambda * np.einsum("itq,jtq,tq->ijt", trace, trace, dx, optimize=True)
        fe = np.einsum("iatq,ak,tq->itk", value, forces, dx, optimize=True)
        element_dofs = basis.element_dofs  # (B, t)
        rows.append(np.broadcast_to(element_dofs[:, None, :], ke.shape).ravel())
        cols.append(np.broadcast_to(element_dofs[None, :, :], ke.shape).ravel())
        values.append(ke.ravel())
        np.add.at(load, element_dofs.ravel(), fe.reshape(-1, forces.shape[1]))
    stiffness = sp.coo_matrix(
        (np.concatenate(values), (np.concatenate(rows), np.concatenate(cols))),
        shape=(n_dof, n_dof),
    ).tocsr()
    return stiffness, load.reshape((n_dof, *body_force.shape[1:]))


def _fixed_nodes(fixed: FixedSpec, points: np.ndarray) -> np.ndarray:
    """(N,) bool clamp mask over the nodes from a mask or a position predicate."""
    if callable(fixed):
        return _fixed_at(fixed, points)
    mask = np.asarray(fixed)
    if mask.dtype != np.bool_ or mask.shape != (len(points),):
        raise ValueError(f"fixed must be a ({len(points)},) bool mask or a callable")
    return mask


def _fixed_at(predicate: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """(M,) bool: the clamp predicate at (M, 3) positions x, m."""
    result = np.asarray(predicate(x), dtype=np.bool_).reshape(-1)
    if result.shape != (len(x),):
        raise ValueError("the fixed callable must return one bool per position")
    return result


# --------------------------------------------------------------------------------------------
# Comparison helpers and closed forms
# --------------------------------------------------------------------------------------------


def relative_l2(displacement: np.ndarray, reference: np.ndarray) -> float:
    """Relative L2 difference ``‖u - u_ref‖ / ‖u_ref‖`` over (V, 3) displacements, m."""
    displacement = np.asarray(displacement, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    return float(np.linalg.norm(displacement - reference) / np.linalg.norm(reference))


def remove_rigid(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(N, 3) displacement u at x less its least-squares rigid part ``t + theta x (x - c)``."""
    r = x - x.mean(axis=0)
    basis = np.zeros((len(x), 3, 6))
    basis[:, :, :3] = np.eye(3)
    # theta x r = -[r]x theta: columns for theta_x, theta_y, theta_z.
    basis[:, 0, 4], basis[:, 0, 5] = r[:, 2], -r[:, 1]
    basis[:, 1, 3], basis[:, 1, 5] = -r[:, 2], r[:, 0]
    basis[:, 2, 3], basis[:, 2, 4] = r[:, 1], -r[:, 0]
    matrix = basis.reshape(-1, 6)
    coefficients = np.linalg.lstsq(matrix, u.ravel(), rcond=None)[0]
    return (u.ravel() - matrix @ coefficients).reshape(-1, 3)


def cantilever_tip_deflection(
    length: float, side: float, *, youngs_modulus: float, poisson_ratio: float, load: float
) -> float:
    """Tip deflection, m, of a clamped square beam under a uniform line load (Timoshenko).

    ``q L⁴/(8 E I) + q L²/(2 κ G A)`` with ``I = a⁴/12``, ``A = a²``, ``κ = 5/6``,
    ``G = E / (2 (1 + ν))``.

    Args:
        length: L, m.
        side: a, the square cross-section's side, m.
        youngs_modulus: E, Pa.
        poisson_ratio: ν.
        load: q, N/m (ρ g a² for self-weight).
    """
    inertia = side**4 / 12.0
    shear_modulus = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    bending = load * length**4 / (8.0 * youngs_modulus * inertia)
    shear = load * length**2 / (2.0 * (5.0 / 6.0) * shear_modulus * side**2)
    return bending + shear
