"""Rigid transforms and point-to-plane ICP (hrstereo.eval.cloud_icp)."""
import logging

import cv2
import numpy as np
import pytest

from hrstereo.errors import ConfigError
from hrstereo.eval.cloud import ReferenceIndex, point_to_plane
from hrstereo.eval.cloud_icp import (apply, check_rigid, read_transform, refine_icp,
                                     rotation_angle_deg)

from test_cloud import box_points, plane_points


def rigid(rvec, t):
    m = np.eye(4)
    m[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float))[0]
    m[:3, 3] = t
    return m


class TestTransform:
    def test_read_with_commas_and_comments(self, tmp_path):
        m = rigid([0.01, -0.02, 0.3], [1.5, -2.0, 0.25])
        text = "# from CloudCompare\n" + "\n".join(", ".join(f"{v:.9f}" for v in row) for row in m)
        (tmp_path / "t.txt").write_text(text + "\n")
        t = read_transform(tmp_path / "t.txt")
        np.testing.assert_allclose(t, m, atol=1e-8)
        np.testing.assert_allclose(t[:3, :3].T @ t[:3, :3], np.eye(3), atol=1e-14)  # snapped

    def test_apply_and_angle(self):
        m = rigid([0, 0, np.pi / 2], [1, 0, 0])
        np.testing.assert_allclose(apply(m, [[1.0, 0, 0]]), [[1, 1, 0]], atol=1e-12)
        assert rotation_angle_deg(m) == pytest.approx(90)

    def test_error_scale(self):
        m = rigid([0.1, 0, 0], [0, 0, 0])
        m[:3, :3] *= 1.01
        with pytest.raises(ConfigError, match="not rigid: its rotation part is not orthonormal"):
            check_rigid(m)

    def test_error_shear(self):
        m = np.eye(4)
        m[0, 1] = 0.02
        with pytest.raises(ConfigError, match="not orthonormal"):
            check_rigid(m)

    def test_error_reflection(self):
        with pytest.raises(ConfigError, match="det R = -1"):
            check_rigid(np.diag([1.0, 1, -1, 1]))

    def test_error_last_row(self):
        m = np.eye(4)
        m[3, 0] = 0.5
        with pytest.raises(ConfigError, match="last row must be 0 0 0 1"):
            check_rigid(m)

    def test_error_file_shape(self, tmp_path):
        (tmp_path / "t.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n")
        with pytest.raises(ConfigError, match=r"4 lines of 4 numbers, got \[4, 4, 4\]"):
            read_transform(tmp_path / "t.txt")

    def test_error_file_words(self, tmp_path):
        (tmp_path / "t.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 x\n0 0 0 1\n")
        with pytest.raises(ConfigError, match="numbers only"):
            read_transform(tmp_path / "t.txt")


class TestIcp:
    def test_recovers_a_small_rigid_perturbation(self):
        rng = np.random.default_rng(0)
        ref, _ = box_points(100_000, rng)
        truth = rigid([0.01, -0.015, 0.02], [0.008, -0.012, 0.005])  # ~1.5 deg, 1.5 cm
        pred = apply(np.linalg.inv(truth), ref[:10_000] + rng.normal(0, 0.001, (10_000, 3)))
        r = refine_icp(pred, ref, None, 0.05)
        assert r.converged and r.rank == 6
        np.testing.assert_allclose(r.transform, truth, atol=2e-4)  # 0.2 mm, 0.01 deg
        assert r.angle_deg == pytest.approx(rotation_angle_deg(truth), abs=0.01)
        assert r.rms_after < 0.5 * r.rms_before
        found = point_to_plane(apply(r.transform, pred), ref, 0.05).error
        exact = point_to_plane(apply(truth, pred), ref, 0.05).error
        assert np.mean(found) == pytest.approx(np.mean(exact), rel=0.02)

    def test_correction_is_relative_to_the_initial_transform(self):
        rng = np.random.default_rng(1)
        ref, _ = box_points(100_000, rng)
        truth = rigid([0.3, 0.1, -0.2], [2.0, 1.0, -0.5])
        initial = truth @ rigid([0, 0, 0], [0.01, 0, 0])  # 1 cm off
        pred = apply(np.linalg.inv(truth), ref[:10_000])
        r = refine_icp(pred, ReferenceIndex(ref), initial, 0.05)
        np.testing.assert_allclose(r.correction @ initial, r.transform, atol=1e-12)
        np.testing.assert_allclose(r.transform, truth, atol=1e-5)

    def test_a_plane_pins_three_degrees_of_freedom(self, caplog):
        rng = np.random.default_rng(2)
        ref, nrm = plane_points(50_000, rng)
        with caplog.at_level(logging.WARNING):
            r = refine_icp(ref[:2000] + 0.01 * nrm, ref, None, 0.05)
        assert r.rank == 3 and "3 of 6 degrees of freedom" in caplog.text
        np.testing.assert_allclose(r.translation, -0.01 * nrm, atol=1e-6)

    def test_error_no_overlap(self):
        rng = np.random.default_rng(3)
        ref, _ = plane_points(1000, rng)
        with pytest.raises(ConfigError, match="closer initial --transform"):
            refine_icp(ref + [0, 0, 5], ref, None, 0.05)
