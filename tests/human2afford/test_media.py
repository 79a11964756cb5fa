import io

import cv2
import numpy as np
import pytest

from human2afford.media import (MediaError, decode_depth, decode_mask, decode_rgb, depth_info,
                                encode_depth, encode_mask, encode_rgb,
                                iter_depth, iter_frames, probe_video)


def _npz(arr) -> io.BytesIO:
    buf = io.BytesIO()
    np.savez_compressed(buf, depth=arr)
    buf.seek(0)
    return buf


def test_depth_is_streamed_frame_by_frame_in_metres():
    mm = (np.arange(5 * 4 * 6, dtype=np.uint16).reshape(5, 4, 6) + 100)
    mm[2, 0, 0] = 0
    frames = dict(iter_depth(_npz(mm), [4, 2]))
    assert sorted(frames) == [2, 4]
    assert frames[4].dtype == np.float32 and np.allclose(frames[4], mm[4] / 1000.0)
    assert frames[2][0, 0] == 0.0
    metres = np.full((3, 2, 2), 0.5, np.float32)
    metres[1, 0, 0] = np.nan
    out = dict(iter_depth(_npz(metres), [1]))
    assert out[1][0, 0] == 0.0 and out[1][1, 1] == 0.5


def test_depth_header_checks():
    assert depth_info(_npz(np.zeros((2, 3, 4), np.uint16))).num_frames == 2
    with pytest.raises(MediaError, match="shape"):
        depth_info(_npz(np.zeros((3, 4), np.uint16)))
    with pytest.raises(MediaError, match="npz"):
        depth_info(io.BytesIO(b"not a zip"))
    with pytest.raises(MediaError, match="frame 5"):
        list(iter_depth(_npz(np.zeros((2, 3, 4), np.uint16)), [5]))


def test_depth_and_mask_png_round_trip():
    d = np.array([[0.0, 0.5123], [1.25, 65.0]], np.float32)
    assert np.allclose(decode_depth(encode_depth(d)), np.round(d * 1000) / 1000, atol=1e-6)
    m = np.array([[True, False], [False, True]])
    assert (decode_mask(encode_mask(m)) == m).all()


def test_a_decode_of_what_was_just_encoded_is_the_decoders_own_answer():
    """The encoders seed the decoders' memo (no PNG decode in the next stage): the image handed
    out must be exactly what decoding the bytes gives, dtype and all, and read-only."""
    from human2afford import media

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    depth = rng.uniform(0, 70, (37, 53)).astype(np.float32)
    depth[0, :5] = [np.nan, np.inf, -1, 0, 65.5356]
    mask = rng.random((37, 53)) > 0.5
    for encode, decode, fresh, image in (
            (encode_rgb, decode_rgb, media._decode_rgb, rgb), (encode_depth, decode_depth, media._decode_depth, depth),
            (encode_mask, decode_mask, media._decode_mask, mask)):
        data = encode(image)
        memo, truth = decode(data), fresh(data)
        assert memo.dtype == truth.dtype and memo.shape == truth.shape and np.array_equal(memo, truth)
        assert not memo.flags.writeable
    assert decode_rgb(encode_rgb(rgb)) is not rgb  # a writeable input is copied, never shared


def test_real_video_is_probed_and_decoded_streaming(realdata):
    clip = realdata / "co-tracker" / "apple.mp4"
    info = probe_video(str(clip))
    assert info.num_frames > 10 and info.width > 0
    frames = dict(iter_frames(str(clip), [0, info.num_frames - 1]))
    assert frames[0].shape == (info.height, info.width, 3)


def test_garbage_is_not_a_video(tmp_path):
    bad = tmp_path / "x.mp4"
    bad.write_text("just text")
    with pytest.raises(MediaError):
        probe_video(str(bad))


def test_probe_keeps_the_frames_it_decodes_only_when_the_clip_fits(realdata):
    clip = str(realdata / "co-tracker" / "apple.mp4")
    kept: dict[int, tuple] = {}
    info = probe_video(clip, lambda i, to_rgb, n: kept.__setitem__(i, (to_rgb, n)), keep_max_bytes=2 ** 30)
    assert sorted(kept) == list(range(info.num_frames))
    frames = dict(iter_frames(clip, [0, info.num_frames // 2, info.num_frames - 1]))
    for i, rgb in frames.items():  # converted after the container closed: the decoder's frames stay valid
        to_rgb, n = kept[i]
        assert np.array_equal(to_rgb(), rgb) and n == rgb.nbytes
    kept.clear()
    assert probe_video(clip, lambda i, to_rgb, n: kept.__setitem__(i, to_rgb), keep_max_bytes=2 ** 20) == info
    assert kept == {}  # too large for the budget: nothing kept, the same answer


def test_a_png_of_a_real_frame_is_smaller_than_the_default_and_lossless(realdata):
    (_, rgb), = iter_frames(str(realdata / "co-tracker" / "apple.mp4"), [0])
    ok, default = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    stored = encode_rgb(rgb)
    assert ok and len(stored) < 0.95 * len(default)
    assert np.array_equal(decode_rgb(stored), rgb)
