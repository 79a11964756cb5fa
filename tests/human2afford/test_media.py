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


# ---- frame folders ----


def _open(uri):
    return open(uri, "rb")


def test_frame_files_decode_exactly_png_and_within_jpeg_error(tmp_path):
    from human2afford.frame_folders import scan_local
    from human2afford.media import iter_frame_files, probe_frame_files
    from tests.helpers import frame_images, write_frames

    images = frame_images(5)
    for ext in (".png", ".jpg"):
        write_frames(tmp_path / ext[1:], images, ext=ext)
        uris = [f.uri for f in scan_local(str(tmp_path / ext[1:]), str(tmp_path)).files]
        info = probe_frame_files(_open, uris, 50.0)
        assert (info.num_frames, info.width, info.height, info.fps) == (5, 64, 48, 50.0)
        frames = dict(iter_frame_files(_open, uris, [4, 0, 2], (64, 48)))
        assert sorted(frames) == [0, 2, 4]
        for i, rgb in frames.items():
            assert rgb.dtype == np.uint8 and rgb.shape == (48, 64, 3)
            if ext == ".png":
                assert np.array_equal(rgb, images[i])
            else:  # what OpenCV itself reads, and within JPEG's loss of the original
                assert np.array_equal(rgb, cv2.cvtColor(cv2.imread(uris[i]), cv2.COLOR_BGR2RGB))
                assert np.abs(rgb.astype(int) - images[i]).mean() < 3


def test_frames_are_ordered_by_the_number_in_their_names(tmp_path):
    from human2afford.frame_folders import frame_number, scan_local
    from human2afford.media import iter_frame_files
    from tests.helpers import frame_images, write_frames

    images = frame_images(12)
    write_frames(tmp_path / "f", images, name="frame_{}", start=0)  # not zero-padded: frame_10 after frame_9
    scan = scan_local(str(tmp_path / "f"), str(tmp_path))
    assert scan.issue is None
    assert [f.name for f in scan.files][8:] == ["frame_8.png", "frame_9.png", "frame_10.png", "frame_11.png"]
    frames = dict(iter_frame_files(_open, [f.uri for f in scan.files], range(12)))
    assert all(np.array_equal(frames[i], images[i]) for i in range(12))
    assert [frame_number(n) for n in ("frame_0000000001.jpg", "00042.png", "P01_01_0000000007.jpg", "x.png")] == \
        [1, 42, 7, None]


def test_frame_files_are_read_only_when_asked_for(tmp_path):
    from human2afford.media import iter_frame_files
    from tests.helpers import frame_images, write_frames

    uris = [str(p) for p in write_frames(tmp_path, frame_images(6))]
    opened = []
    frames = dict(iter_frame_files(lambda uri: (opened.append(uri), open(uri, "rb"))[1], uris, [3, 1]))
    assert sorted(frames) == [1, 3] and opened == [uris[1], uris[3]]  # in order, nothing else read
    with pytest.raises(MediaError, match="frame 6 is past the folder's 6 frames"):
        list(iter_frame_files(_open, uris, [6]))
    with pytest.raises(MediaError, match="frames differ in size"):  # changed since ingest
        list(iter_frame_files(_open, uris, [0], (32, 24)))


def test_bad_frame_files_raise_media_errors_naming_the_frame(tmp_path):
    import struct
    import zlib

    from human2afford.media import decode_frame_file, image_header, probe_frame_files
    from tests.helpers import frame_images, write_frames

    uris = [str(p) for p in write_frames(tmp_path / "ok", frame_images(4))]
    good = open(uris[0], "rb").read()
    assert image_header(good) == ("png", 64, 48)
    jpeg = cv2.imencode(".jpg", np.zeros((24, 40, 3), np.uint8))[1].tobytes()
    assert image_header(jpeg) == ("jpeg", 40, 24)
    with pytest.raises(MediaError, match=r"f \(frame 3\) is empty"):
        decode_frame_file(b"", "f (frame 3)")
    with pytest.raises(MediaError, match="not a JPEG or PNG image"):
        decode_frame_file(b"just some text, named .jpg", "f")
    for data in (good[: len(good) // 2], jpeg[: len(jpeg) // 2]):
        with pytest.raises(MediaError, match="truncated or corrupt"):
            decode_frame_file(data, "f")
    # a bomb: a tiny PNG whose header claims 70000 x 70000 pixels is refused before decoding
    ihdr = struct.pack(">IIBBBBB", 70000, 70000, 8, 2, 0, 0, 0)
    chunk = lambda kind, body: struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))  # noqa: E731
    bomb = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 1000)) + chunk(b"IEND", b"")
    with pytest.raises(MediaError, match="megapixels are refused"):
        decode_frame_file(bomb, "f")
    # a folder whose third frame is another size
    cv2.imwrite(uris[2], np.zeros((24, 32, 3), np.uint8))
    with pytest.raises(MediaError, match=r"frames differ in size: frame_0000000003.png \(frame 2\) is 32x24, frame 0 is 64x48"):
        probe_frame_files(_open, uris, 30.0)
    with pytest.raises(MediaError, match="cannot be read"):
        probe_frame_files(_open, [uris[0], str(tmp_path / "gone.png")], 30.0)


def test_probe_keeps_the_frames_of_a_folder_that_fits(tmp_path):
    from human2afford.media import probe_frame_files
    from tests.helpers import frame_images, write_frames

    images = frame_images(4)
    uris = [str(p) for p in write_frames(tmp_path, images)]
    kept = {}
    probe_frame_files(_open, uris, 30.0, lambda i, to_rgb, n: kept.__setitem__(i, (to_rgb(), n)), 4 * 64 * 48 * 3)
    assert sorted(kept) == [0, 1, 2, 3] and all(np.array_equal(kept[i][0], images[i]) for i in kept)
    kept.clear()
    probe_frame_files(_open, uris, 30.0, lambda i, to_rgb, n: kept.__setitem__(i, to_rgb), 4 * 64 * 48 * 3 - 1)
    assert kept == {}
