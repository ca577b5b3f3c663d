"""Ground-truth fields: evaluation, analytic derivatives, the global source and local maxima.

Reference values below were measured with this module (``global_source`` / ``local_maxima``)
and cross-checked against a dense brute-force grid (``test_global_source_beats_dense_grid``);
they are recorded so a change in the numerics shows up here.
"""

from __future__ import annotations

import numpy as np
import pytest

from scenarios import GaussianMixtureField, builtin_names, load_scenario


def field_of(name: str) -> GaussianMixtureField:
    return GaussianMixtureField.from_scenario(load_scenario(name))


def random_points(field: GaussianMixtureField, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return field.lower + rng.random((n, 2)) * (field.upper - field.lower)


# --- evaluation ---------------------------------------------------------------------------------


def test_value_formula() -> None:
    f = GaussianMixtureField([((1.0, 2.0), 2.0, 0.5), ((0.0, 0.0), 1.0, 1.0)], [[-3, 3], [-3, 3]])
    x = np.array([0.5, 1.0])
    expected = 2.0 * np.exp(-(0.25 + 1.0) / 0.5) + np.exp(-(0.25 + 1.0) / 2.0)
    assert f.value(x[None])[0] == pytest.approx(expected, rel=1e-15)


def test_shapes_follow_leading_axes() -> None:
    f = field_of("case4")
    assert f.value(np.zeros((7, 2))).shape == (7,)
    assert f.value(np.zeros(2)).shape == ()
    assert f.value(np.zeros((3, 4, 2))).shape == (3, 4)
    assert f.gradient(np.zeros((7, 2))).shape == (7, 2)
    assert f.hessian(np.zeros((7, 2))).shape == (7, 2, 2)
    assert np.array_equal(f(np.ones((2, 2))), f.value(np.ones((2, 2))))
    with pytest.raises(ValueError, match=r"points must have shape \(\.\.\., 2\) \(got \(4, 3\)\)"):
        f.value(np.zeros((4, 3)))


@pytest.mark.parametrize("name", builtin_names())
def test_gradient_matches_finite_differences(name: str) -> None:
    f = field_of(name)
    p = random_points(f, 50)
    h = 1e-6 * float(np.max(f.upper - f.lower))
    fd = np.stack([(f.value(p + h * e) - f.value(p - h * e)) / (2 * h) for e in np.eye(2)], axis=-1)
    # Central differences: error O(h^2 f''') plus rounding ~1e-16 / h.
    np.testing.assert_allclose(f.gradient(p), fd, atol=1e-8, rtol=1e-6)


@pytest.mark.parametrize("name", builtin_names())
def test_hessian_matches_finite_differences(name: str) -> None:
    f = field_of(name)
    p = random_points(f, 50, seed=1)
    h = 1e-5 * float(np.max(f.upper - f.lower))
    fd = np.stack(
        [(f.gradient(p + h * e) - f.gradient(p - h * e)) / (2 * h) for e in np.eye(2)], axis=-1
    )
    np.testing.assert_allclose(f.hessian(p), fd, atol=1e-8, rtol=1e-5)
    np.testing.assert_allclose(f.hessian(p), np.swapaxes(f.hessian(p), -1, -2))


def test_grid_helper() -> None:
    f = field_of("case2")
    g = f.grid(5, 3)
    assert g.x.shape == (5,) and g.y.shape == (3,) and g.values.shape == (3, 5)
    assert g.points.shape == (15, 2)
    np.testing.assert_array_equal(g.values.ravel(), f.value(g.points))
    assert (g.x[0], g.x[-1], g.y[0], g.y[-1]) == (0.0, 2.4, 0.0, 2.4)
    assert f.grid(4).values.shape == (4, 4)
    with pytest.raises(ValueError, match=r"at least 2 nodes per axis \(got 1 x 4\)"):
        f.grid(1, 4)


@pytest.mark.parametrize(
    ("peaks", "bounds", "match"),
    [
        ([], [[0, 1], [0, 1]], "at least one peak"),
        ([((0, 0), 1.0, 0.0)], [[0, 1], [0, 1]], r"sigma must be > 0 \(got \[0\.0\]\)"),
        ([((0, 0), 1.0, 1.0)], [[1, 0], [0, 1]], "bounds must be ordered"),
        ([((0, np.nan), 1.0, 1.0)], [[0, 1], [0, 1]], "must be finite"),
        ([((0, 0), 1.0, 1.0)], [0, 1], r"bounds must be \[\[xmin, xmax\], \[ymin, ymax\]\]"),
    ],
)
def test_constructor_rejects_bad_input(peaks, bounds, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        GaussianMixtureField(peaks, bounds)


def test_field_is_immutable() -> None:
    f = field_of("case1")
    with pytest.raises(ValueError, match="read-only"):
        f.centers[0, 0] = 3.0


# --- the global source --------------------------------------------------------------------------


@pytest.mark.parametrize("name", builtin_names())
def test_global_source_beats_dense_grid(name: str) -> None:
    f = field_of(name)
    n = 1201  # 0.04 m spacing on the 48 m arena, 2 mm on case 2's
    g = f.grid(n)
    j, i = np.unravel_index(np.argmax(g.values), g.values.shape)
    grid_best = np.array([g.x[i], g.y[j]])
    spacing = (f.upper - f.lower) / (n - 1)
    loc, value = f.global_source()
    assert np.all(np.abs(loc - grid_best) <= spacing)
    assert value >= g.values.max()
    assert np.all(loc >= f.lower) and np.all(loc <= f.upper)


@pytest.mark.parametrize("name", builtin_names())
def test_global_source_is_stationary(name: str) -> None:
    f = field_of(name)
    loc, value = f.global_source()
    assert value == f.value(loc)
    # Polished by Newton steps: the gradient is at rounding level, far below what ε = 5 cm needs.
    assert np.linalg.norm(f.gradient(loc)) < 1e-12


def test_global_source_is_cached_and_copied() -> None:
    f = field_of("case4")
    loc, _ = f.global_source()
    loc[:] = 0.0
    again, value = f.global_source()
    assert np.linalg.norm(again - [21.0, 19.0]) < 1e-3 and value > 1.39


def test_argmax_moves_when_peaks_overlap() -> None:
    # The tallest peak is at the origin, but its neighbour lifts the field to its right.
    f = GaussianMixtureField([((0.0, 0.0), 1.0, 1.0), ((1.0, 0.0), 0.9, 1.0)], [[-3, 3], [-3, 3]])
    loc, value = f.global_source()
    # Reference: brute force along the x axis (the maximum lies on it by symmetry), 3 µm steps.
    x = np.linspace(-3.0, 3.0, 2_000_001)
    ref = x[np.argmax(f.value(np.column_stack([x, np.zeros_like(x)])))]
    assert loc[0] == pytest.approx(ref, abs=3e-6) and abs(loc[1]) < 1e-12
    assert loc[0] == pytest.approx(0.464957, abs=1e-6)
    assert value > f.value(np.zeros(2)) + 0.1


def test_global_source_on_the_boundary() -> None:
    # A source outside the arena: the argmax sits on the nearest edge, not at the centre.
    f = GaussianMixtureField([((2.0, 0.5), 1.0, 1.0)], [[0, 1], [0, 1]])
    loc, value = f.global_source()
    np.testing.assert_allclose(loc, [1.0, 0.5], atol=1e-12)
    assert value == pytest.approx(np.exp(-0.5))


def test_narrow_peak_between_grid_nodes_is_found() -> None:
    # Much narrower than the multi-start grid spacing (48 / 60 = 0.8 m): found via its centre.
    f = GaussianMixtureField(
        [((0.0, 0.0), 1.0, 10.0), ((5.37, -3.11), 2.0, 0.05)], [[-24, 24], [-24, 24]]
    )
    loc, value = f.global_source()
    np.testing.assert_allclose(loc, [5.37, -3.11], atol=1e-3)
    assert value > 2.0


# --- recorded reference values for the built-ins ------------------------------------------------


def test_case2_global_source() -> None:
    # Measured: (1.898603467, 2.293715603), f = 1.000570105. The 0.5 peak at (1.5, 0.5) pulls
    # the argmax 6.4 mm from the tallest peak's centre (1.9, 2.3): inside ε, but not on it.
    loc, value = field_of("case2").global_source()
    np.testing.assert_allclose(loc, [1.898603467, 2.293715603], atol=1e-8)
    assert value == pytest.approx(1.000570105, abs=1e-9)
    assert 0.005 < np.linalg.norm(loc - [1.9, 2.3]) < 0.05


def test_case2_local_maxima() -> None:
    maxima = field_of("case2").local_maxima()
    assert len(maxima) == 2
    (_, value), (loc2, value2) = maxima
    assert value == field_of("case2").global_source()[1]
    # The second peak's maximum rides up the big peak's slope: 0.26 m from its own centre.
    np.testing.assert_allclose(loc2, [1.557074694, 0.756836121], atol=1e-8)
    assert value2 == pytest.approx(0.870105711, abs=1e-9)


def test_case4_one_global_and_five_local_maxima() -> None:
    f = field_of("case4")
    loc, value = f.global_source()
    # Measured: (20.99987038, 18.99997531), f = 1.400004368: the 1.0 peak and the 0.4 bump at
    # (21, 19), nudged by the far bumps' tails.
    assert value == pytest.approx(1.40, abs=1e-3)
    np.testing.assert_allclose(loc, [21.0, 19.0], atol=1e-3)
    maxima = f.local_maxima()
    assert len(maxima) == 6
    np.testing.assert_array_equal(maxima[0].location, loc)
    others = maxima[1:]
    expected = {  # bump centre -> measured maximum (location, value)
        (0.0, 15.0): ((0.568279488, 15.108194607), 0.432565445),
        (0.0, -15.0): ((-0.055914736, -14.999922733), 0.401481687),
        (-15.0, -15.0): ((-14.943783607, -14.999997124), 0.401473080),
        (-19.0, 10.0): ((-18.998699348, 10.000336571), 0.400028255),
        (21.0, -19.0): ((20.999770627, -18.999517836), 0.400019367),
    }
    for (centre, (ref_loc, ref_value)), m in zip(expected.items(), others, strict=True):
        assert np.linalg.norm(m.location - centre) < 0.6
        np.testing.assert_allclose(m.location, ref_loc, atol=1e-7)
        assert m.value == pytest.approx(ref_value, abs=1e-8)
        assert not m.on_boundary


@pytest.mark.parametrize(("name", "count"), [("case1", 1), ("case3", 4), ("smoke", 1)])
def test_other_builtins_maxima_counts(name: str, count: int) -> None:
    maxima = field_of(name).local_maxima()
    assert len(maxima) == count
    values = [v for _, v in maxima]
    assert values == sorted(values, reverse=True)


# --- the local-maximum rule ---------------------------------------------------------------------


def test_interior_peak_leaves_no_boundary_maxima() -> None:
    # The grid's edge nodes are no lower than their in-arena neighbours only where the field
    # rises outward; here it falls towards every edge, so only the peak is a maximum.
    f = GaussianMixtureField([((0.5, 0.5), 1.0, 0.3)], [[0, 1], [0, 1]])
    maxima = f.local_maxima()
    assert len(maxima) == 1
    np.testing.assert_allclose(maxima[0].location, [0.5, 0.5], atol=1e-12)


def test_edge_and_corner_maxima_are_kept() -> None:
    # Peak right of the arena: edge maximum. Peak beyond a corner: corner maximum.
    edge = GaussianMixtureField([((2.0, 0.5), 1.0, 1.0)], [[0, 1], [0, 1]]).local_maxima()
    assert len(edge) == 1 and edge[0].on_boundary
    corner = GaussianMixtureField([((2.0, 2.0), 1.0, 1.0)], [[0, 1], [0, 1]]).local_maxima()
    assert len(corner) == 1 and corner[0].on_boundary
    np.testing.assert_allclose(corner[0].location, [1.0, 1.0])


def test_saddle_between_equal_peaks_is_not_a_maximum() -> None:
    f = GaussianMixtureField([((-1.0, 0.0), 1.0, 0.8), ((1.0, 0.0), 1.0, 0.8)], [[-3, 3], [-3, 3]])
    maxima = f.local_maxima()
    # Two maxima, each pulled 0.12 m towards the other; the saddle at the origin is rejected.
    assert len(maxima) == 2
    np.testing.assert_allclose(
        sorted(m.location[0] for m in maxima), [-0.879732, 0.879732], atol=1e-6
    )
    assert maxima[0].value == pytest.approx(maxima[1].value, rel=1e-12)


def test_merged_peaks_give_one_maximum() -> None:
    # Two peaks closer than ~2 sigma merge into one hump: one maximum, between them.
    f = GaussianMixtureField([((-0.3, 0.0), 1.0, 1.0), ((0.3, 0.0), 1.0, 1.0)], [[-3, 3], [-3, 3]])
    maxima = f.local_maxima()
    assert len(maxima) == 1
    np.testing.assert_allclose(maxima[0].location, [0.0, 0.0], atol=1e-10)


def test_local_maxima_unpack_and_tolerance() -> None:
    f = field_of("case4")
    _, value = f.local_maxima()[0]
    assert value == pytest.approx(1.4, abs=1e-3)
    # A merge distance wider than the bumps' spacing folds maxima together.
    assert len(f.local_maxima(tol=100.0)) == 1
