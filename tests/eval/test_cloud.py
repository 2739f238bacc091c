"""Point-to-plane cloud errors (hrstereo.eval.cloud) against exact synthetic geometry."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from hrstereo.errors import ConfigError
from hrstereo.eval.cloud import FIT_POINTS, ReferenceIndex, check_cloud, point_to_plane


def plane_points(n, rng, size=1.0, origin=(0, 0, 0), normal=(0.3, -0.2, 1.0)):
    """n uniform points on a size x size square of the plane through origin with normal."""
    nrm = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.cross(nrm, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    a, b = rng.random((2, n)) * size
    return np.asarray(origin) + a[:, None] * u + b[:, None] * v, nrm


def box_points(n, rng, dims=(1.0, 0.7, 0.5), margin=0.0):
    """n uniform points on the faces of an axis-aligned box (0..dims), with their face normals;
    margin > 0 keeps the points that far from every edge."""
    d = np.asarray(dims, float)
    faces = [(ax, side) for ax in range(3) for side in (0.0, 1.0)]
    areas = np.array([np.prod(np.delete(d, ax)) for ax, _ in faces])
    pick = rng.choice(6, n, p=areas / areas.sum())
    p = np.empty((n, 3))
    normals = np.zeros((n, 3))
    for k, (ax, side) in enumerate(faces):
        m = pick == k
        others = [a for a in range(3) if a != ax]
        for a in others:
            p[m, a] = margin + rng.random(m.sum()) * (d[a] - 2 * margin)
        p[m, ax] = side * d[ax]
        normals[m, ax] = 1.0
    return p, normals


class TestCheckCloud:
    def test_returns_float64_copy(self):
        p = np.ones((4, 3), np.float32)
        out = check_cloud(p, "x")
        assert out.dtype == np.float64 and out.shape == (4, 3)

    def test_error_shape(self):
        with pytest.raises(ValueError, match=r"must be \(N, 3\), got shape \(4, 2\)"):
            check_cloud(np.zeros((4, 2)), "predicted cloud")

    def test_error_empty(self):
        with pytest.raises(ConfigError, match="predicted cloud: empty cloud"):
            check_cloud(np.zeros((0, 3)), "predicted cloud")

    def test_error_nan(self):
        p = np.zeros((5, 3))
        p[3, 1] = np.nan
        with pytest.raises(ConfigError, match="1 of 5 points are not finite .* row 3"):
            check_cloud(p, "reference cloud")

    def test_error_radius(self):
        with pytest.raises(ValueError, match="radius must be"):
            point_to_plane(np.zeros((3, 3)), np.zeros((3, 3)), radius=0)


class TestPointToPlane:
    def test_identical_clouds_give_zero(self):
        rng = np.random.default_rng(0)
        # two planar patches more than a radius apart: every ball sees one exact plane
        a, _ = plane_points(3000, rng)
        b, _ = plane_points(3000, rng, origin=(0, 0, 2.0), normal=(-0.5, 0.1, 1))
        ref = np.vstack([a, b])
        e = point_to_plane(ref, ref, 0.05)
        assert e.matched.all()
        assert np.abs(e.error).max() < 1e-9

    @pytest.mark.parametrize("n_ref", [2000, 300_000])  # exact balls, and sampled dense balls
    def test_plane_shifted_along_normal(self, n_ref):
        rng = np.random.default_rng(1)
        ref, nrm = plane_points(n_ref, rng)
        inner = ref[(np.abs(ref - ref.mean(0)) < 0.35).all(1)][:2000]  # away from the border
        e = point_to_plane(inner + 0.01 * nrm, ref, 0.05)
        assert e.matched.all()
        np.testing.assert_allclose(e.error, 0.01, atol=1e-9)
        if n_ref > 100_000:  # the dense ball was fitted from a sample, not all its points
            assert (e.fitted < FIT_POINTS).all() and np.median(e.neighbours) > 10 * FIT_POINTS

    @pytest.mark.parametrize("ref_sigma", [0.0, 0.001])
    def test_noisy_box_gives_sigma_sqrt_2_over_pi(self, ref_sigma):
        # Isotropic N(0, sigma) noise has an N(0, sigma) component along each face normal, whose
        # absolute value has mean sigma * sqrt(2 / pi). With n = 20000 points that mean has a
        # standard deviation of sigma * sqrt(1 - 2 / pi) / sqrt(n) = 0.43% of it, so 3% is
        # 7 standard deviations; a 1 mm noisy reference fitted from >= 16 sampled points adds
        # at most (0.25 mm)^2 in quadrature, 0.4% of the mean. Points keep a radius from the
        # edges, where a ball would see two faces.
        rng = np.random.default_rng(2)
        sigma, r = 0.004, 0.05
        ref, _ = box_points(400_000, rng)
        ref += rng.normal(0, ref_sigma, ref.shape) if ref_sigma else 0
        pred, _ = box_points(20_000, rng, margin=r + 4 * sigma)
        pred += rng.normal(0, sigma, pred.shape)
        e = point_to_plane(pred, ref, r)
        assert e.matched.all()
        assert e.error.mean() == pytest.approx(sigma * np.sqrt(2 / np.pi), rel=0.03)

    def test_points_without_neighbours_are_unmatched(self):
        rng = np.random.default_rng(3)
        ref, nrm = plane_points(5000, rng)
        near = ref[:10] + 0.02 * nrm
        far = ref[10:15] + 0.2 * nrm  # beyond the radius: no reference point at all
        e = point_to_plane(np.vstack([near, far]), ref, 0.05)
        np.testing.assert_allclose(e.error[:10], 0.02, atol=1e-9)
        assert np.isnan(e.error[10:]).all() and (e.neighbours[10:] == 0).all()
        assert e.matched.sum() == 10

    def test_three_neighbours_fit_a_plane_two_do_not(self):
        tri = np.array([[0.0, 0, 0], [0.03, 0, 0], [0, 0.03, 0]])
        q = np.array([[0.01, 0.01, 0.005]])
        e = point_to_plane(q, tri, 0.05)
        assert e.fitted[0] == 3 and e.error[0] == pytest.approx(0.005, abs=1e-12)
        e = point_to_plane(q, tri[:2], 0.05)
        assert e.fitted[0] == 2 and np.isnan(e.error[0])

    def test_collinear_neighbours_are_unmatched(self):
        line = np.stack([np.linspace(0, 0.04, 9), np.zeros(9), np.zeros(9)], 1)
        e = point_to_plane(np.array([[0.02, 0.01, 0.0]]), line, 0.05)
        assert e.fitted[0] == 9 and np.isnan(e.error[0])

    def test_result_does_not_depend_on_the_batch(self):
        rng = np.random.default_rng(4)
        ref, _ = box_points(200_000, rng)
        ref += rng.normal(0, 0.002, ref.shape)
        pred, _ = box_points(3000, rng)
        pred += rng.normal(0, 0.004, pred.shape)
        index = ReferenceIndex(ref)
        whole = point_to_plane(pred, index, 0.05).error
        part = point_to_plane(pred[1000:1100], index, 0.05).error
        np.testing.assert_array_equal(part, whole[1000:1100])

    def test_neighbour_estimate_matches_the_true_count(self):
        rng = np.random.default_rng(5)
        ref, _ = box_points(300_000, rng)
        pred, _ = box_points(2000, rng, margin=0.06)
        e = point_to_plane(pred, ref, 0.05)
        true = cKDTree(ref).query_ball_point(pred, 0.05, return_length=True)
        ratio = e.neighbours / true
        assert np.median(np.abs(ratio - 1)) < 0.15  # a sample of ~32-64 from ~1000

    def test_large_coordinates_keep_their_precision(self):
        rng = np.random.default_rng(6)
        ref, nrm = plane_points(20_000, rng, origin=(512_345.0, 5_432_100.0, 250.0))
        e = point_to_plane(ref[:500] + 0.003 * nrm, ref, 0.05)
        np.testing.assert_allclose(e.error, 0.003, atol=1e-7)  # UTM-sized, sub-um
