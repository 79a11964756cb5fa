"""human2afford/motion.py: pixel tests the stages build on."""
import cv2
import numpy as np

from human2afford.motion import max_channel_difference, moved_with


def test_max_channel_difference_is_the_exact_absolute_difference():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (31, 47, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (31, 47, 3), dtype=np.uint8)
    b[0, 0], a[0, 0] = (255, 0, 7), (0, 255, 7)  # the extremes: 255, not a saturated or wrapped value
    want = np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=2)
    got = max_channel_difference(a, b[:, :, :])
    assert got.dtype == np.uint8 and np.array_equal(got, want) and got[0, 0] == 255
    assert np.array_equal(max_channel_difference(a[:, ::-1], b[:, ::-1]), want[:, ::-1])  # views, not copies


def test_moved_with_finds_the_pixels_carried_by_the_motion():
    """A square shifted by 5 px on a still, textured background: the square's pixels moved with
    the shift (matching colour there, changed in place); the background stayed."""
    rng = np.random.default_rng(2)
    background = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    a, b = background.copy(), background.copy()
    square = rng.integers(0, 256, (20, 20, 3), dtype=np.uint8)
    a[20:40, 20:40] = square
    b[20:40, 25:45] = square
    shift = np.array([[1, 0, 5], [0, 1, 0]], np.float64)  # a -> b
    went = moved_with(a, b, shift, match_tol=10, change_tol=10)
    assert went[22:38, 22:38].mean() > 0.95
    assert went[:15].mean() < 0.02 and went[45:].mean() < 0.02


def test_moved_with_arrived_leaves_out_the_smooth_background_ahead_of_the_object():
    """On a smooth background the strip the object moves into passes the plain test (covered in b,
    carried onto more of the same background, which matches); with ``arrived`` it does not, since
    nothing came where it lands. The textured object's own pixels pass both."""
    rng = np.random.default_rng(3)
    a = np.full((60, 80, 3), 120, np.uint8) + rng.integers(0, 4, (60, 80, 3), dtype=np.uint8)
    b = a.copy()
    square = rng.integers(0, 256, (20, 20, 3), dtype=np.uint8)
    a[20:40, 20:40] = square
    b[20:40, 28:48] = square
    shift = np.array([[1, 0, 8], [0, 1, 0]], np.float64)
    plain = moved_with(a, b, shift, match_tol=18, change_tol=30)
    arrived = moved_with(a, b, shift, match_tol=18, change_tol=30, arrived=True)
    ahead = (slice(22, 38), slice(41, 47))  # background in a, the square in b
    assert plain[ahead].mean() > 0.9 and arrived[ahead].mean() < 0.05
    assert plain[22:38, 22:38].mean() > 0.9 and arrived[22:38, 22:38].mean() > 0.9
    assert not arrived[:15].any() and not arrived[45:].any()


def test_a_still_camera_behind_a_moving_textured_body_is_still():
    """A textured sweater moving in front of a still room must not read as the camera turning:
    a good share of the background points stay put, and the corners are spread over the frame."""
    from human2afford.motion import camera_motion

    rng = np.random.default_rng(3)
    room = cv2.GaussianBlur((rng.random((240, 320)) * 255).astype(np.uint8), (9, 9), 3)  # faint texture
    room = (128 + (room.astype(int) - 128) // 3).astype(np.uint8)
    sweater = (rng.random((110, 140)) * 255).astype(np.uint8)  # a knit: corners everywhere
    a, b = room.copy(), room.copy()
    a[60:170, 90:230] = sweater
    b[66:176, 98:238] = sweater  # the body moved 8 px right and 6 px down; the room did not
    k = (300.0, 300.0, 160.0, 120.0)
    moved = camera_motion(a, b, np.ones(a.shape, bool), k)
    assert moved.points > 0 and moved.rotation_deg == 0.0
    turned = camera_motion(room, np.roll(room, 12, axis=1), np.ones(room.shape, bool), k)  # everything moved
    assert turned.rotation_deg > 1.0
