import numpy as np
import pytest

from human2afford.geometry import (backproject, gripper_rotation, hand_mask, hand_mask_box, matrix_from_quat,
                                   palm_normal, project,
                                   quat_from_matrix, symmetric_rotation_error_deg)


def _random_rotation(rng):
    q = rng.normal(size=4)
    return matrix_from_quat(q / np.linalg.norm(q))


def test_quaternion_round_trip_and_canonical_sign():
    rng = np.random.default_rng(0)
    for _ in range(50):
        r = _random_rotation(rng)
        q = quat_from_matrix(r)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-9
        assert np.allclose(matrix_from_quat(q), r, atol=1e-9)


def test_backproject_inverts_project():
    p = np.array([0.1, -0.05, 0.7])
    uv = project(p, 500.0, 510.0, 320.0, 240.0)
    assert np.allclose(backproject(uv[0], uv[1], p[2], 500.0, 510.0, 320.0, 240.0), p)


def test_gripper_frame_follows_the_conventions():
    a, b = np.array([0.0, 0.0, 0.5]), np.array([0.05, 0.0, 0.5])
    n = np.array([0.0, 0.3, 1.0])
    r = gripper_rotation(a, b, n)
    assert np.allclose(r[:, 1], [1, 0, 0])                       # y: a -> b
    assert np.allclose(r[:, 2], np.array([0, 0.3, 1]) / np.linalg.norm([0, 0.3, 1]))  # z: palm normal (already orthogonal)
    assert np.allclose(r[:, 0], np.cross(r[:, 1], r[:, 2]))      # x = y cross z
    assert np.isclose(np.linalg.det(r), 1.0)


def test_palm_normal_right_and_left():
    j = np.zeros((21, 3))
    j[5] = [0.03, -0.08, 0.0]   # index MCP: right hand, palm towards the camera, thumb side +x
    j[17] = [-0.03, -0.07, 0.0]
    assert np.allclose(palm_normal(j, "right"), [0, 0, -1])
    assert np.allclose(palm_normal(j, "left"), [0, 0, 1])


def test_symmetric_error_ignores_a_half_turn_about_z():
    r = _random_rotation(np.random.default_rng(3))
    rz = np.diag([-1.0, -1.0, 1.0])
    assert symmetric_rotation_error_deg(r @ rz, r) == pytest.approx(0, abs=1e-4)
    rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    assert symmetric_rotation_error_deg(r @ rx, r) == pytest.approx(90, abs=1e-4)


def test_intrinsics_from_fov_centre_and_focal_length():
    from human2afford.geometry import intrinsics_from_fov

    fx, fy, cx, cy = intrinsics_from_fov(640, 480, 90.0)
    assert fx == pytest.approx(320.0) and fy == fx
    assert (cx, cy) == (319.5, 239.5)
    # the outer pixel edges (u = -0.5 and u = w - 0.5) lie at +-hfov/2
    fx, _, cx, _ = intrinsics_from_fov(368, 480, 60.0)
    assert np.degrees(np.arctan((367.5 - cx) / fx)) == pytest.approx(30.0)
    assert np.degrees(np.arctan((-0.5 - cx) / fx)) == pytest.approx(-30.0)
    for bad in ((0, 480, 60.0), (640, 480, 0.0), (640, 480, 180.0)):
        with pytest.raises(ValueError):
            intrinsics_from_fov(*bad)


@pytest.mark.parametrize("shape,axis,dtype", [((21,), None, np.float64), ((20,), None, np.float32),
                                              ((300, 2), 0, np.float32), ((301, 2), 0, np.float64), ((1,), None, np.float64)])
def test_median_is_numpys_median(shape, axis, dtype):
    from human2afford.geometry import median

    rng = np.random.default_rng(3)
    for _ in range(50):
        a = rng.normal(size=shape).astype(dtype)
        expected = np.median(a, axis=axis)
        got = median(a, axis=axis)
        assert np.asarray(got).dtype == np.asarray(expected).dtype and np.array_equal(got, expected)


def test_point_extent_is_the_covariance_spread():
    from stages.track import point_extent

    pts = np.random.default_rng(4).normal(size=(40, 2)).astype(np.float32) * [30, 5]
    assert np.array_equal(point_extent(pts), np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(pts.T)), 0)))


def test_a_hand_drawn_in_its_box_is_the_whole_frames_drawing_there_and_nothing_outside():
    rng = np.random.default_rng(1)
    shape = (120, 160)
    for _ in range(300):  # hands in the frame, across its edges and outside it
        uv = rng.uniform(-30, 190, 2) + rng.normal(0, 15, (21, 2))
        cam = None if rng.random() < 0.2 else np.c_[rng.normal(0, 0.1, (21, 2)), rng.uniform(0.03, 1.5, 21)]
        margin, pad = int(rng.integers(0, 8)), int(rng.integers(0, 8))
        full = hand_mask(uv, cam, shape, 300.0, 0.008, margin)
        y0, x0, patch = hand_mask_box(uv, cam, shape, 300.0, 0.008, margin, pad)
        h, w = patch.shape
        assert np.array_equal(full[y0:y0 + h, x0:x0 + w], patch)
        full[y0:y0 + h, x0:x0 + w] = False
        assert not full.any()


@pytest.mark.parametrize("seed", range(6))
def test_dilate_ellipse_is_opencvs_elliptic_dilation_pixel_for_pixel(seed):
    import cv2

    from human2afford.geometry import dilate_ellipse

    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(40, 500)), int(rng.integers(40, 700))
    mask = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(1, 4))):  # convex polygons, as the tips' hulls are, some off the image
        pts = rng.integers(-50, [w + 50, h + 50], size=(int(rng.integers(3, 8)), 2)).astype(np.int32)
        cv2.fillConvexPoly(mask, cv2.convexHull(pts), 1)
    mask |= (rng.random((h, w)) > 0.998).astype(np.uint8)  # and scattered pixels: many runs per row
    for r in (1, 5, 16, 17, 40, int(rng.integers(41, 260))):
        element = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        assert np.array_equal(dilate_ellipse(mask, r), cv2.dilate(mask, element).astype(bool)), r
    assert not dilate_ellipse(np.zeros((5, 7), bool), 30).any()
