"""The swept surface: which lattice links a ribbon cuts (against closed-form counts and exact
surfaces), degenerate ribbons, restricted ranges, distances, storage, and grid against brute force.

Lattice links in these tests are all pairs of sites within 1.8 s (offsets with |d|^2 = 1, 2, 3).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from metacut.errors import SimulationError
from metacut.geometry.swept_surface import (
    CROSS_TOLERANCE,
    LARGE_TRIANGLE_CELLS,
    SweptSurface,
    distances_to_surface,
    segments_cross_brute,
)

S = 0.002  # lattice spacing, m
SHAPE = (8, 7, 6)  # lattice sites along x, y, z
UP_Z = np.array([0.0, 0.0, S])  # one lattice step along z, m


def lattice(shape=SHAPE, spacing=S):
    """(N, 3) sites key * s and the (L, 2) links within 1.8 s."""
    keys = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)
    sites = keys.astype(np.float64) * spacing
    links = cKDTree(sites).query_pairs(1.8 * spacing, output_type="ndarray")
    return sites, links


def sweep(surface, polylines, stroke=0):
    """Append the ribbons between consecutive polylines; the ranges appended."""
    return [
        surface.append_ribbon(previous, current, stroke)
        for previous, current in itertools.pairwise(polylines)
    ]


def straight_blade(x, y0, y1, z, samples=8):
    """(samples + 1, 3) blade along +y at (x, z)."""
    y = np.linspace(y0, y1, samples + 1)
    return np.stack([np.full_like(y, x), y, np.full_like(y, z)], axis=1)


def planar_stroke(x0, z_values, *, y0=-S, y1=7 * S, samples=8):
    """A blade along +y at x = x0 moved along +z through z_values: the normal, front, is +x."""
    surface = SweptSurface()
    ranges = sweep(surface, [straight_blade(x0, y0, y1, z, samples) for z in z_values])
    return surface, ranges


def crossing_reference(triangles, starts, ends):
    """(M,) bool by the module's crossing rule, in numpy over every (segment, triangle) pair."""
    a, b, c = (triangles[None, :, k] for k in range(3))
    p, q = starts[:, None], ends[:, None]
    normal = np.cross(b - a, c - a)
    area = np.linalg.norm(normal, axis=-1)
    edge = np.sqrt(
        np.max([((b - a) ** 2).sum(-1), ((c - a) ** 2).sum(-1), ((c - b) ** 2).sum(-1)], 0)
    )
    ok = area > CROSS_TOLERANCE * edge**2
    unit = normal / np.where(ok, area, 1.0)[..., None]
    length = np.linalg.norm(q - p, axis=-1)
    tol = CROSS_TOLERANCE * (edge + length)
    side_p = ((p - a) * unit).sum(-1)
    side_q = ((q - a) * unit).sum(-1)
    opposite = ((side_p < -tol) & (side_q >= -tol)) | ((side_q < -tol) & (side_p >= -tol))
    d = q - p
    volumes = [(d * np.cross(u - p, v - p)).sum(-1) for u, v in ((a, b), (b, c), (c, a))]
    volumes = np.stack(volumes)
    through = (volumes >= 0).all(0) | (volumes <= 0).all(0)
    through &= ~(volumes == 0).all(0)
    return (ok & opposite & through).any(axis=1)


def distance_reference(triangles, points):
    """(M,) distance to the nearest triangle: projection if it falls inside, else nearest edge."""
    best = np.full(len(points), np.inf)
    for a, b, c in triangles:
        n = np.cross(b - a, c - a)
        n2 = n @ n
        distances = []
        for u, v in ((a, b), (b, c), (c, a)):
            e = v - u
            t = np.clip(((points - u) @ e) / max(e @ e, 1e-300), 0.0, 1.0)
            distances.append(np.linalg.norm(points - u - t[:, None] * e, axis=1))
        d = np.min(distances, axis=0)
        if n2 > 0:
            projected = points - ((points - a) @ n / n2)[:, None] * n
            w = [np.cross(v - u, projected - u) @ n for u, v in ((a, b), (b, c), (c, a))]
            inside = np.all(np.stack(w) >= 0, axis=0)
            d = np.where(inside, np.abs((points - a) @ n) / np.sqrt(n2), d)
        best = np.minimum(best, d)
    return best


@pytest.mark.parametrize("x0", [3.3 * S, 3 * S], ids=["between-columns", "through-sites"])
@pytest.mark.parametrize("aligned", [False, True], ids=["offset", "on-sites"])
def test_planar_ribbon_cuts_exactly_the_links_across_it(x0, aligned):
    """A planar ribbon x = x0 covering the lattice's y and z extent. Links from a column behind to
    the next: offsets (1, dy, dz) with dy, dz in -1..1, each (ny - |dy|)(nz - |dz|) times, so
    sum = (3 ny - 2)(3 nz - 2) = 19 * 16 = 304. With x0 on a column, its sites are on the front
    (+x) side: the links from the column behind are cut, those to the column ahead are not.
    On-sites: blade samples at the sites' y and frames at their z, so links pass exactly through
    ribbon vertices and shared edges (watertightness)."""
    sites, links = lattice()
    if aligned:
        surface, _ = planar_stroke(x0, np.arange(-1, 7) * S, samples=8)  # y = -s .. 7s step s
    else:
        surface, _ = planar_stroke(x0, np.arange(-1.5, 7.0, 0.37) * S)
    cut = surface.segments_cross(sites[links[:, 0]], sites[links[:, 1]])
    x = sites[links][:, :, 0]
    expected = (x.min(axis=1) < x0) & (x.max(axis=1) >= x0)
    assert expected.sum() == (3 * SHAPE[1] - 2) * (3 * SHAPE[2] - 2) == 304
    np.testing.assert_array_equal(cut, expected)
    # the other direction of every link gives the same answer
    np.testing.assert_array_equal(
        surface.segments_cross(sites[links[:, 1]], sites[links[:, 0]]), cut
    )


def test_tilted_planar_ribbon_cuts_the_links_whose_ends_lie_on_both_sides():
    """A plane with normal ~(1, 0.3, -0.2) through the lattice's middle, swept by a long blade:
    a link is cut iff its ends have opposite signs of the plane distance (none is on it)."""
    sites, links = lattice()
    normal = np.array([1.0, 0.3, -0.2])
    normal /= np.linalg.norm(normal)
    center = sites.mean(axis=0) + 0.17 * S
    blade_dir = np.cross(normal, [0.0, 0.0, 1.0])
    blade_dir /= np.linalg.norm(blade_dir)
    motion = np.cross(normal, blade_dir)  # blade x motion = normal: front is +normal
    alpha = np.linspace(-20 * S, 20 * S, 9)
    polylines = [center + alpha[:, None] * blade_dir + w * motion for w in np.arange(-20, 21) * S]
    surface = SweptSurface()
    sweep(surface, polylines)
    side = (sites - center) @ normal
    assert np.abs(side).min() > 1e-3 * S
    expected = side[links[:, 0]] * side[links[:, 1]] < 0
    cut = surface.segments_cross(sites[links[:, 0]], sites[links[:, 1]])
    assert expected.sum() > 200
    np.testing.assert_array_equal(cut, expected)


def test_arc_stroke_cuts_the_links_across_the_cylinder():
    """A vertical blade (along y) whose point runs along an arc of radius R about a vertical axis,
    from 10 to 80 degrees in 1-degree frames: the swept surface is a cylinder patch. A link is cut
    iff its segment meets the cylinder at an angle within the arc. Links within the chords'
    sagitta R (1 - cos 0.5 deg) of the cylinder, grazing it, or meeting it within 1.5 degrees of
    the arc's ends are left out as ambiguous."""
    sites, links = lattice()
    axis = np.array([-0.1 * S, 0.0, -0.3 * S])
    radius = 5.3 * S
    theta = np.radians(np.arange(10.0, 80.5, 1.0))
    y = np.linspace(-S, 7 * S, 9)
    polylines = [
        axis + np.stack([np.full(9, radius * np.cos(t)), y, np.full(9, radius * np.sin(t))], 1)
        for t in theta
    ]
    surface = SweptSurface()
    sweep(surface, polylines)
    cut = surface.segments_cross(sites[links[:, 0]], sites[links[:, 1]])

    p = sites[links[:, 0]][:, [0, 2]] - axis[[0, 2]]
    d = sites[links[:, 1]][:, [0, 2]] - sites[links[:, 0]][:, [0, 2]]
    # |p + t d| = R: (d.d) t^2 + 2 (p.d) t + p.p - R^2 = 0
    qa, qb, qc = (d * d).sum(1), 2 * (p * d).sum(1), (p * p).sum(1) - radius**2
    disc = qb**2 - 4 * qa * qc
    root = np.sqrt(np.maximum(disc, 0.0))
    sagitta = radius * (1 - np.cos(np.radians(0.5)))
    r_ends = np.stack([np.linalg.norm(p, axis=1), np.linalg.norm(p + d, axis=1)], 1)
    ambiguous = (np.abs(r_ends - radius) < 2 * sagitta).any(1) | (
        (disc > 0) & (root / np.maximum(qa, 1e-300) < 0.05)
    )
    expected = np.zeros(len(links), dtype=bool)
    for sign in (-1.0, 1.0):
        t = (-qb + sign * root) / (2 * np.maximum(qa, 1e-300))
        hit = (disc > 0) & (qa > 0) & (t >= 0) & (t <= 1)
        angle = np.degrees(np.arctan2(p[:, 1] + t * d[:, 1], p[:, 0] + t * d[:, 0]))
        ambiguous |= hit & ((np.abs(angle - 10) < 1.5) | (np.abs(angle - 80) < 1.5))
        expected |= hit & (angle > 10) & (angle < 80)
    clear = ~ambiguous
    assert clear.sum() > 0.9 * len(links) and expected[clear].sum() > 100
    np.testing.assert_array_equal(cut[clear], expected[clear])


def test_a_stroke_that_stops_cuts_nothing_ahead_of_the_blade():
    """The blade runs along +z from z = -1.5 s and stops at z = 3.4 s: a link across x0 = 3.3 s is
    cut iff it meets the plane at z < 3.4 s (meeting points lie at z = k s or k s +- 0.3 s)."""
    sites, links = lattice()
    x0 = 3.3 * S
    surface, _ = planar_stroke(x0, np.linspace(-1.5 * S, 3.4 * S, 14))
    p, q = sites[links[:, 0]], sites[links[:, 1]]
    t = (x0 - p[:, 0]) / np.where(q[:, 0] != p[:, 0], q[:, 0] - p[:, 0], np.inf)
    z_meet = p[:, 2] + t * (q[:, 2] - p[:, 2])
    across = (np.minimum(p[:, 0], q[:, 0]) < x0) & (np.maximum(p[:, 0], q[:, 0]) > x0)
    expected = across & (z_meet < 3.4 * S)
    cut = surface.segments_cross(p, q)
    assert 0 < expected.sum() < across.sum()
    np.testing.assert_array_equal(cut, expected)


def test_an_endpoint_on_the_surface_belongs_to_its_front_side():
    """Blade along +x swept along +y: the ribbon lies in z = 0 with its front at +z. A segment that
    ends on it (or within the tolerance, 1e-12 relative, behind it) crosses when it comes from
    behind and not from the front; one lying in it never crosses. The grid finds the touching
    triangle even when the endpoint sits just below the cells of the plane (as brute force does)."""
    surface = SweptSurface()
    sweep(
        surface,
        [straight_blade(0.0, 0.0, 0.01, 0.0)[:, [1, 0, 2]] + [0, y, 0] for y in (0, 0.004, 0.01)],
    )
    assert np.allclose(surface.triangles[:, :, 2], 0.0)
    point = np.array([0.0031, 0.0047, 0.0])
    starts = point + np.array(
        [[0, 0, -S], [0, 0, S], [0, 0, -S], [0, 0, -S], [-S, 0, 0], [0, 0, S]]
    )
    ends = point + np.array(
        [[0, 0, 0], [0, 0, 0], [0, 0, -1e-17], [0, 0, -1e-9], [S, 0, 0], [0, 0, 1e-17]]
    )
    expected = [True, False, True, False, False, False]
    np.testing.assert_array_equal(surface.segments_cross(starts, ends), expected)
    np.testing.assert_array_equal(surface.segments_cross(ends, starts), expected)
    brute = segments_cross_brute(surface._triangles, starts, ends, 0, surface.triangle_count)
    np.testing.assert_array_equal(brute, expected)


def test_degenerate_ribbons_store_nothing_and_cut_nothing():
    sites, links = lattice()
    p, q = sites[links[:, 0]], sites[links[:, 1]]
    blade = straight_blade(3.3 * S, -S, 7 * S, 2.5 * S)
    surface = SweptSurface()
    assert surface.append_ribbon(blade, blade, 0) == range(0, 0)  # the blade did not move
    point = np.repeat(blade[:1], 9, axis=0)
    assert surface.append_ribbon(point, point + UP_Z, 0) == range(0, 0)  # zero-length blade
    assert surface.triangle_count == 0 and not surface.segments_cross(p, q).any()
    assert np.isinf(surface.distance_to_surface(sites)).all()

    pivot = blade.copy()  # turned about its first sample: one triangle of the first quad is flat
    pivot[:, 2] += np.linspace(0.0, S, 9)
    assert len(surface.append_ribbon(blade, pivot, 0)) == 2 * 8 - 1
    assert surface.segments_cross(p, q).any()

    # explicitly degenerate triangles (a point, a segment) are kept as given and skipped
    flat = np.array(
        [[[0.0, 0.0, 0.0]] * 3, [[0.0, 0.0, 0.0], [0.01, 0.01, 0.01], [0.02, 0.02, 0.02]]]
    )
    degenerate = SweptSurface.from_arrays(flat, np.zeros(2, dtype=np.int64))
    starts = np.array([[0.01, 0.0, 0.01], [-0.001, -0.001, -0.001]])
    ends = np.array([[0.0, 0.01, 0.01], [0.001, 0.001, 0.001]])
    assert not degenerate.segments_cross(starts, ends).any()
    np.testing.assert_allclose(
        degenerate.distance_to_surface(np.array([[0.01, 0.0, 0.01]])), [np.sqrt(2 / 3) * 0.01]
    )


def test_restricted_range_equals_the_full_test_on_those_triangles():
    """Each frame's range gives what a surface of only that frame's triangles gives (and what
    brute force gives), for every link near a curving, deepening, tilting stroke."""
    sites, links = lattice()
    p, q = sites[links[:, 0]], sites[links[:, 1]]
    polylines = []
    for f in range(12):
        angle = 0.1 * f
        top = np.array([3.3 * S + 0.4 * S * np.sin(angle), 7 * S, 1.1 * f * S * (1 + 0.05 * f)])
        tilt = np.array([0.3 * np.sin(2 * angle), -8 * S - 0.2 * f * S, 0.5 * S * np.cos(angle)])
        polylines.append(top + np.linspace(0, 1, 9)[:, None] * tilt)
    surface = SweptSurface()
    ranges = sweep(surface, polylines)
    triangles, strokes = surface.triangles, surface.triangle_strokes
    total = np.zeros(len(links), dtype=bool)
    for r in ranges:
        part = surface.segments_cross(p, q, triangle_range=r)
        alone = SweptSurface.from_arrays(triangles[r.start : r.stop], strokes[r.start : r.stop])
        np.testing.assert_array_equal(part, alone.segments_cross(p, q))
        np.testing.assert_array_equal(part, segments_cross_brute(triangles, p, q, r.start, r.stop))
        total |= part
    assert 0 < total.sum() < len(links)
    np.testing.assert_array_equal(total, surface.segments_cross(p, q))


def test_crossings_agree_with_the_numpy_reference_on_random_segments():
    rng = np.random.default_rng(3)
    polylines = [
        np.cumsum(rng.normal(0, 0.004, (7, 3)), axis=0) + f * rng.normal(0.003, 0.002, 3)
        for f in range(6)
    ]
    surface = SweptSurface()
    sweep(surface, polylines)
    starts = rng.uniform(-0.02, 0.03, (3000, 3))
    ends = starts + rng.normal(0, 0.006, (3000, 3))
    cut = surface.segments_cross(starts, ends)
    assert 50 < cut.sum() < 2950
    np.testing.assert_array_equal(cut, crossing_reference(surface.triangles, starts, ends))


def test_distance_agrees_with_brute_force_and_the_closed_form():
    """Against the numpy reference on a curved sweep, and on a planar rectangle x = x0,
    y in [y0, y1], z in [z0, z1]: d = |(x - x0, y - clamp(y), z - clamp(z))|."""
    rng = np.random.default_rng(5)
    x0, y0, y1, z0, z1 = 0.004, -0.002, 0.014, 0.001, 0.009
    surface, _ = planar_stroke(x0, np.linspace(z0, z1, 7), y0=y0, y1=y1)
    points = rng.uniform(-0.01, 0.02, (2000, 3))
    closed = np.linalg.norm(
        [
            points[:, 0] - x0,
            points[:, 1] - np.clip(points[:, 1], y0, y1),
            points[:, 2] - np.clip(points[:, 2], z0, z1),
        ],
        axis=0,
    )
    np.testing.assert_allclose(surface.distance_to_surface(points), closed, rtol=1e-12, atol=1e-15)

    polylines = [
        np.cumsum(rng.normal(0, 0.003, (9, 3)), axis=0) + f * np.array([0.001, 0.0, 0.002])
        for f in range(8)
    ]
    curved = SweptSurface()
    sweep(curved, polylines)
    reference = distance_reference(curved.triangles, points)
    np.testing.assert_allclose(curved.distance_to_surface(points), reference, rtol=1e-10)
    limited = curved.distance_to_surface(points, max_distance=0.004)
    near = reference <= 0.004
    assert 100 < near.sum() < len(points)
    np.testing.assert_allclose(limited[near], reference[near], rtol=1e-10)
    assert np.isinf(limited[~near]).all()


def test_storage_doubles_and_the_grid_follows_appends_and_rebuilds():
    """600 ribbons: capacity doubles (from 64) and is never reallocated per frame; then far larger
    triangles arrive (the cell grows) and one huge triangle goes on the large list; the grid
    answers as brute force throughout."""
    rng = np.random.default_rng(11)
    surface = SweptSurface()
    capacities = set()
    blade = straight_blade(0.0, 0.0, 0.03, 0.0)
    for f in range(600):
        moved = blade + np.array([0.0002 * np.sin(0.05 * f), 0.0, 0.0008])
        surface.append_ribbon(blade, moved, f // 100)
        blade = moved
        capacities.add(surface.capacity)
    assert surface.triangle_count == 600 * 16
    assert sorted(capacities) == [64 * 2**k for k in range(len(capacities))]
    assert surface.capacity == 16384 and 0.003 < surface.cell_size < 0.005
    np.testing.assert_array_equal(np.unique(surface.triangle_strokes), np.arange(6))

    starts = rng.uniform([-0.01, -0.01, -0.01], [0.01, 0.04, 0.5], (1000, 3))
    ends = starts + rng.normal(0, 0.01, (1000, 3))

    def agrees():
        np.testing.assert_array_equal(
            surface.segments_cross(starts, ends),
            segments_cross_brute(surface._triangles, starts, ends, 0, surface.triangle_count),
        )

    agrees()
    cell = surface.cell_size
    huge = np.array([[[-1.0, -1.0, 0.2], [1.0, -1.0, 0.21], [0.0, 1.0, 0.22]]])
    surface.append_triangles(huge, 6)  # one blade jump: listed apart, the cell stays
    assert surface.cell_size == cell
    np.testing.assert_array_equal(surface.grid.large_triangles, [surface.triangle_count - 1])
    agrees()
    big = straight_blade(0.0, 0.0, 0.3, 0.0, samples=8)
    step = np.array([0.0, 0.0, 0.05])
    for _ in range(100):  # a fast, long blade: 1600 large triangles, more than 1/8 of all
        surface.append_ribbon(big, big + step, 7)
        big = big + step
    assert surface.cell_size > 4 * cell
    assert len(surface.grid.large_triangles) < LARGE_TRIANGLE_CELLS
    agrees()
    points = starts[:300]
    everything = distances_to_surface(
        surface._triangles, surface.grid, points, 0, surface.triangle_count, np.inf
    )
    np.testing.assert_array_equal(
        surface.distance_to_surface(points, max_distance=0.01),
        np.where(everything <= 0.01, everything, np.inf),
    )


def test_arrays_round_trip():
    surface, _ = planar_stroke(3.3 * S, np.linspace(0, 5 * S, 6))
    surface.append_ribbon(straight_blade(0, 0, S, 0), straight_blade(S, 0, S, S), 3)
    arrays = surface.to_arrays()
    assert arrays["triangles"].shape == (surface.triangle_count, 3, 3)
    assert arrays["triangle_strokes"].dtype == np.int64 and arrays["cell_size"].shape == ()
    restored = SweptSurface.from_arrays(**arrays)
    np.testing.assert_array_equal(restored.triangles, surface.triangles)
    np.testing.assert_array_equal(restored.triangle_strokes, surface.triangle_strokes)
    assert restored.cell_size == surface.cell_size
    sites, links = lattice()
    np.testing.assert_array_equal(
        restored.segments_cross(sites[links[:, 0]], sites[links[:, 1]]),
        surface.segments_cross(sites[links[:, 0]], sites[links[:, 1]]),
    )
    with pytest.raises(ValueError, match="read-only"):
        surface.triangles[0, 0, 0] = 1.0


def test_bad_input_is_refused_with_the_parameter_named():
    surface = SweptSurface()
    blade = straight_blade(0, 0, S, 0)
    with pytest.raises(SimulationError, match=r"previous and current must both be \(B \+ 1, 3\)"):
        surface.append_ribbon(blade, blade[:-1], 0)
    with pytest.raises(SimulationError, match=r"current must be finite coordinates .* non-finite"):
        surface.append_ribbon(blade, blade * np.nan, 0)
    with pytest.raises(
        SimulationError,
        match=r"previous must be finite coordinates in m of shape \(N, 3\), got shape \(9, 2\)",
    ):
        surface.append_ribbon(blade[:, :2], blade, 0)
    with pytest.raises(SimulationError, match="stroke must be an integer id, got True"):
        surface.append_ribbon(blade, blade + S, True)
    surface.append_ribbon(blade, blade + UP_Z, 0)
    with pytest.raises(
        SimulationError, match=r"triangle_range must be a range of step 1 within 0..16"
    ):
        surface.segments_cross(blade, blade, triangle_range=range(0, 17))
    with pytest.raises(
        SimulationError, match=r"ends must be finite coordinates in m of shape \(9, 3\)"
    ):
        surface.segments_cross(blade, blade[:3])
    with pytest.raises(SimulationError, match="max_distance must be a number >= 0 m"):
        surface.distance_to_surface(blade, max_distance=-1.0)


coordinate = st.integers(-8, 8).map(lambda k: k / 8.0) | st.floats(-1.0, 1.0)


@settings(max_examples=60, deadline=None)
@given(
    samples=st.integers(1, 4),
    frames=st.integers(2, 4),
    data=st.data(),
)
def test_random_ribbons_never_raise_and_the_grid_equals_brute_force(samples, frames, data):
    """Coordinates on a coarse grid (k/8: coincident points, shared planes, links through vertices
    and edges) or anywhere; frames may repeat (zero motion)."""
    polyline = st.lists(
        st.tuples(coordinate, coordinate, coordinate), min_size=samples + 1, max_size=samples + 1
    )
    polylines = [np.array(data.draw(polyline))]
    for _ in range(frames - 1):
        still = data.draw(st.booleans())
        polylines.append(polylines[-1].copy() if still else np.array(data.draw(polyline)))
    segments = np.array(
        data.draw(st.lists(st.tuples(*[coordinate] * 6), min_size=1, max_size=40))
    ).reshape(-1, 2, 3)
    surface = SweptSurface(capacity=1)
    ranges = sweep(surface, polylines, stroke=data.draw(st.integers(0, 3)))
    starts, ends = segments[:, 0].copy(), segments[:, 1].copy()
    count = surface.triangle_count
    np.testing.assert_array_equal(
        surface.segments_cross(starts, ends),
        segments_cross_brute(surface._triangles, starts, ends, 0, count),
    )
    for r in ranges:
        np.testing.assert_array_equal(
            surface.segments_cross(starts, ends, triangle_range=r),
            segments_cross_brute(surface._triangles, starts, ends, r.start, r.stop),
        )
    brute = distances_to_surface(surface._triangles, surface.grid, starts, 0, count, np.inf)
    limited = surface.distance_to_surface(starts, max_distance=0.3)
    np.testing.assert_array_equal(limited, np.where(brute <= 0.3, brute, np.inf))
