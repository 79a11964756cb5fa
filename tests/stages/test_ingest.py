import json
import os
from pathlib import Path

import numpy as np
import pytest

from human2afford.config import IngestConfig
from human2afford.inputs import list_clips
from human2afford.storage import Storage
from stages.base import StageContext
from stages.ingest import IngestStage
from tests.helpers import hand_rows, write_depth, write_sidecar, write_video

INTR = {"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}


def _ingest(root: Path):
    storage = Storage()
    stage = IngestStage(IngestConfig(), StageContext(storage=storage, input_root=str(root)))
    stage.setup()
    refs = list_clips(str(root), storage)
    result = stage.process_batch(refs)
    by_name = {Path(r.clip_uri).name: r.reason for r in result.rejects}
    return result.outputs, by_name


def test_a_good_clip_with_sidecar_is_ingested(tmp_path):
    write_video(tmp_path / "good.mp4")
    write_depth(tmp_path / "good.depth.npz", 6, (64, 48))
    write_sidecar(tmp_path / "good.json", intrinsics=INTR, action="pick up", object="mug",
                  depth="good.depth.npz", hands=[hand_rows(2)])
    outputs, rejects = _ingest(tmp_path)
    assert rejects == {}
    (clip,) = outputs
    assert (clip.num_frames, clip.width, clip.height) == (6, 64, 48)
    assert clip.instruction == "pick up the mug" and clip.hands[0].frame == 2
    assert clip.depth_uri == str(tmp_path / "good.depth.npz")


def _case(tmp_path: Path, name: str, sidecar: dict | str | None = None, depth: tuple | None = None) -> None:
    write_video(tmp_path / f"{name}.mp4")
    if depth is not None:
        write_depth(tmp_path / f"{name}.depth.npz", *depth)
    if isinstance(sidecar, str):
        (tmp_path / f"{name}.json").write_text(sidecar)
    elif sidecar is not None:
        write_sidecar(tmp_path / f"{name}.json", **sidecar)


BAD_SIDECARS = {
    "corrupt_json": ("{ not json", "not valid JSON"),
    "json_list": ("[1, 2]", "must hold a JSON object"),
    "joints_20": ({"hands": [hand_rows(0, joints=20)]}, "21 joints"),
    "joints_nan": ('{"hands": [{"frame": 0, "side": "right", "joints_cam": ' + json.dumps([[0, 0, 0.5]] * 20)[:-1]
                   + ', [NaN, 0, 0.5]], "joints_uv": ' + json.dumps([[1, 1]] * 21) + "}]}", "NaN or inf"),
    "joints_inf": ('{"hands": [{"frame": 0, "side": "right", "joints_cam": ' + json.dumps([[0, 0, 0.5]] * 21)
                   + ', "joints_uv": ' + json.dumps([[1, 1]] * 20)[:-1] + ', [Infinity, 1]]}]}', "NaN or inf"),
    "hand_past_end": ({"hands": [hand_rows(99)]}, "past the video"),
    "zero_fx": ({"intrinsics": dict(INTR, fx=0.0)}, "greater than 0"),
    "negative_fy": ({"intrinsics": dict(INTR, fy=-5.0)}, "greater than 0"),
    "depth_escape": ({"depth": "../../etc/passwd"}, "leaves the input root"),
    "depth_absolute": ({"depth": "/etc/passwd"}, "leaves the input root"),
    "depth_missing": ({"depth": "nope.npz"}, "not found"),
}


@pytest.mark.parametrize("name", sorted(BAD_SIDECARS))
def test_bad_sidecars_are_rejected_with_reason(tmp_path, name):
    sidecar, reason = BAD_SIDECARS[name]
    _case(tmp_path, name, sidecar)
    outputs, rejects = _ingest(tmp_path)
    assert outputs == [] and reason in rejects[f"{name}.mp4"]


def test_depth_with_wrong_frames_or_size(tmp_path):
    _case(tmp_path, "frames", {"depth": "frames.depth.npz"}, depth=(5, (64, 48)))
    _case(tmp_path, "size", {"depth": "size.depth.npz"}, depth=(6, (32, 48)))
    _, rejects = _ingest(tmp_path)
    assert "5 frames but the video has 6" in rejects["frames.mp4"]
    assert "32x48 but the video is 64x48" in rejects["size.mp4"]


def test_bad_video_files(tmp_path):
    (tmp_path / "zero.mp4").write_bytes(b"")
    (tmp_path / "text.mp4").write_text("this is not a video\n" * 20)
    write_video(tmp_path / "one.mp4", frames=1)
    good = write_video(tmp_path / "full.mp4", frames=12).read_bytes()
    (tmp_path / "truncated.mp4").write_bytes(good[: len(good) // 2])
    # an unknown codec: the sample entry's fourcc no decoder knows
    (tmp_path / "codec.mp4").write_bytes(good.replace(b"avc1", b"qqq9"))
    outputs, rejects = _ingest(tmp_path)
    assert [Path(o.clip_uri).name for o in outputs] == ["full.mp4"]
    assert rejects["zero.mp4"] == "empty file (0 bytes)"
    assert rejects["text.mp4"].startswith("unreadable video")
    assert "1 frame(s)" in rejects["one.mp4"]
    assert rejects["truncated.mp4"].startswith("unreadable video")
    assert rejects["codec.mp4"].startswith("unreadable video")


def test_symlinks_leaving_the_root_are_not_followed(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    write_video(outside / "secret.mp4")
    root = tmp_path / "root"
    root.mkdir()
    os.symlink(outside / "secret.mp4", root / "link.mp4")
    write_video(root / "inside.mp4")
    os.symlink(root / "inside.mp4", root / "alias.mp4")  # stays inside: fine, and the same clip under two names
    outputs, rejects = _ingest(root)
    assert rejects == {"link.mp4": "symlink leaves the input root; not followed",
                       "inside.mp4": "the same bytes as alias.mp4 (curated once, there)"}
    assert sorted(Path(o.clip_uri).name for o in outputs) == ["alias.mp4"]


def test_non_utf8_and_very_long_names(tmp_path):
    raw = os.fsencode(str(tmp_path)) + b"/caf\xe9.mp4"
    with open(raw, "wb") as f:
        f.write(write_video(tmp_path / "tmp.mp4").read_bytes())
    long_name = "x" * 240 + ".mp4"
    (tmp_path / "tmp.mp4").rename(tmp_path / long_name)
    outputs, rejects = _ingest(tmp_path)
    assert [Path(o.clip_uri).name for o in outputs] == [long_name]
    (name, reason), = rejects.items()
    assert "not valid UTF-8" in reason and "caf" in name


def _tagged_video(path: Path, tags: dict[str, str], size=(64, 48)) -> Path:
    """A real Matroska video whose container carries ``tags`` (Matroska keeps any tag)."""
    import av
    import numpy as np

    w, h = size
    with av.open(str(path), "w") as out:
        out.metadata.update(tags)
        stream = out.add_stream("libx264", rate=30)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        for i in range(4):
            frame = av.VideoFrame.from_ndarray(np.full((h, w, 3), 40 * i, np.uint8), format="rgb24")
            out.mux(stream.encode(frame))
        out.mux(stream.encode(None))
    return path


def test_intrinsics_come_from_sidecar_container_or_default_fov(tmp_path):
    """Each clip says where its intrinsics came from: the sidecar wins, then the container (a
    calibration tag, or a 35 mm-equivalent focal length), then the configured field of view."""
    import math

    write_video(tmp_path / "a_sidecar.mp4")
    write_sidecar(tmp_path / "a_sidecar.json", intrinsics=INTR)
    _tagged_video(tmp_path / "b_calibrated.mkv", {"intrinsics": "70.5,71.0,32.0,24.5"})
    _tagged_video(tmp_path / "c_phone.mkv", {"com.apple.quicktime.camera.focal_length.35mm_equivalent": "26"})
    write_video(tmp_path / "d_plain.mp4")
    outputs, rejects = _ingest(tmp_path)
    assert rejects == {}
    by = {Path(c.clip_uri).stem: c for c in outputs}
    k = lambda c: (c.fx, c.fy, c.cx, c.cy)
    assert by["a_sidecar"].intrinsics_source == "sidecar" and k(by["a_sidecar"]) == (60.0, 60.0, 31.5, 23.5)
    assert by["b_calibrated"].intrinsics_source == "container"
    assert k(by["b_calibrated"]) == pytest.approx((70.5, 71.0, 32.0, 24.5))
    f35 = 26 * math.hypot(64, 48) / math.hypot(36, 24)  # the 35 mm equivalent is defined on the diagonal
    assert by["c_phone"].intrinsics_source == "container" and by["c_phone"].fx == pytest.approx(f35, rel=1e-5)
    plain = by["d_plain"]
    assert plain.intrinsics_source == "default-fov"
    assert plain.fx == pytest.approx(32 / math.tan(math.radians(30)), rel=1e-5)  # 60 deg across 64 px
    assert (plain.cx, plain.cy) == (31.5, 23.5)
# ---- MCAP recordings ----


def test_a_recording_with_sidecar_takes_intrinsics_from_its_camera_info(tmp_path):
    from tests.helpers import RECORDING_K, write_recording

    write_recording(tmp_path / "rec.mcap", frames=6)
    write_sidecar(tmp_path / "rec.json", action="pick up", object="mug", hands=[hand_rows(4)])
    write_recording(tmp_path / "own_k.mcap", frames=6, depth=None)
    write_sidecar(tmp_path / "own_k.json", intrinsics=INTR)
    outputs, rejects = _ingest(tmp_path)
    assert rejects == {}
    clips = {Path(c.clip_uri).name: c for c in outputs}
    rec = clips["rec.mcap"]
    assert (rec.container, rec.num_frames, rec.width, rec.height) == ("mcap", 6, 64, 48)
    assert (rec.fx, rec.fy, rec.cx, rec.cy) == pytest.approx(RECORDING_K)
    assert rec.depth_uri == rec.clip_uri and rec.depth_topic and rec.color_topic
    assert rec.instruction == "pick up the mug" and rec.hands[0].frame == 4
    own = clips["own_k.mcap"]
    assert (own.fx, own.cx) == (INTR["fx"], INTR["cx"]) and own.depth_uri is None


def test_bad_recordings_are_rejected_with_reason(tmp_path):
    from tests.helpers import write_recording

    write_recording(tmp_path / "late.mcap", frames=4, depth_delay_ms=10.0)
    write_recording(tmp_path / "hands.mcap", frames=4)
    write_sidecar(tmp_path / "hands.json", hands=[hand_rows(4)])  # frames count colour messages: 0..3
    write_recording(tmp_path / "npz.mcap", frames=4)
    write_sidecar(tmp_path / "npz.json", depth="npz.depth.npz")
    (tmp_path / "junk.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    (tmp_path / "empty.mcap").write_bytes(b"")
    storage = Storage()
    stage = IngestStage(IngestConfig(mcap_sync_tolerance_s=0.005), StageContext(storage=storage, input_root=str(tmp_path)))
    result = stage.process_batch(list_clips(str(tmp_path), storage))
    rejects = {Path(r.clip_uri).name: r.reason for r in result.rejects}
    assert result.outputs == []
    assert "never matches a colour frame" in rejects["late.mcap"]
    assert "frame 4 is past" in rejects["hands.mcap"]
    assert "sidecar 'depth' is for videos" in rejects["npz.mcap"]
    assert rejects["junk.mcap"].startswith("unusable MCAP recording")
    assert rejects["empty.mcap"] == "empty file (0 bytes)"


def test_a_split_bag_is_one_recording(tmp_path):
    from human2afford.frames import frame_source
    from tests.helpers import recording_frames, write_recording

    bag = tmp_path / "bag"
    bag.mkdir()
    write_recording(bag / "bag_0.mcap", frames=3)
    write_recording(bag / "bag_1.mcap", frames=3, start_frame=3)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n"
                                       "  relative_file_paths:\n  - bag_0.mcap\n  - bag_1.mcap\n")
    write_sidecar(bag / "bag_0.json", hands=[hand_rows(5)])  # frame 5 is in the second file
    outputs, rejects = _ingest(tmp_path)
    assert rejects == {"bag_1.mcap": "part 2 of the 2-file split bag bag/ (metadata.yaml); read as one "
                                     "recording with its first part bag_0.mcap"}
    (clip,) = outputs
    assert clip.num_frames == 6 and clip.recording_uris == [str(bag / "bag_0.mcap"), str(bag / "bag_1.mcap")]
    source = frame_source(clip.container)
    rgb, _ = recording_frames(6, (64, 48))
    (i, frame), = source.rgb(lambda uri: open(uri, "rb"), clip, [4])
    assert i == 4 and np.array_equal(frame, rgb[4])
    (_, depth), = source.depth(lambda uri: open(uri, "rb"), clip, [5])
    assert np.allclose(depth[5, 5], 0.55)


# ---- frame folders ----


def test_a_frame_folder_with_sidecar_is_ingested(tmp_path):
    """``NAME/`` of numbered frames with ``NAME.json`` beside it: fps, intrinsics, hands and depth
    from the sidecar; the frames are those written."""
    from human2afford.frames import frame_source
    from tests.helpers import frame_images, write_frames

    images = frame_images(6)
    write_frames(tmp_path / "P01_01", images, ext=".png")
    write_depth(tmp_path / "P01_01.depth.npz", 6, (64, 48))
    write_sidecar(tmp_path / "P01_01.json", fps=50.0, intrinsics=INTR, action="open", object="drawer",
                  depth="P01_01.depth.npz", hands=[hand_rows(5)])
    outputs, rejects = _ingest(tmp_path)
    assert rejects == {}
    (clip,) = outputs
    assert clip.clip_uri == str(tmp_path / "P01_01") + "/" and clip.container == "frames"
    assert (clip.num_frames, clip.width, clip.height, clip.fps) == (6, 64, 48, 50.0)
    assert (clip.fx, clip.fy, clip.cx, clip.cy, clip.intrinsics_source) == (60.0, 60.0, 31.5, 23.5, "sidecar")
    assert clip.instruction == "open the drawer" and clip.hands[0].frame == 5
    assert clip.depth_uri == str(tmp_path / "P01_01.depth.npz")
    assert clip.recording_uris == [str(tmp_path / "P01_01" / f"frame_{i:010d}.png") for i in range(1, 7)]
    frames = dict(frame_source(clip.container).rgb(lambda uri: open(uri, "rb"), clip, [0, 5]))
    assert np.array_equal(frames[0], images[0]) and np.array_equal(frames[5], images[5])


def test_frame_folder_fps_comes_from_the_sidecar_else_the_config(tmp_path):
    import math

    from tests.helpers import frame_images, write_frames

    for name in ("a_sidecar", "b_config"):
        write_frames(tmp_path / name, frame_images(3), ext=".jpg")
    write_sidecar(tmp_path / "a_sidecar.json", fps=59.94)
    storage = Storage()
    refs = list_clips(str(tmp_path), storage)
    for config, expect_b in ((IngestConfig(), 30.0), (IngestConfig(frames_fps=50.0), 50.0)):
        stage = IngestStage(config, StageContext(storage=storage, input_root=str(tmp_path)))
        by = {Path(c.clip_uri).name: c for c in stage.process_batch(refs).outputs}
        assert by["a_sidecar"].fps == 59.94 and by["b_config"].fps == expect_b
    # no intrinsics anywhere: the configured field of view, as for a video without container tags
    plain = by["b_config"]
    assert plain.intrinsics_source == "default-fov"
    assert plain.fx == pytest.approx(32 / math.tan(math.radians(30)), rel=1e-5) and (plain.cx, plain.cy) == (31.5, 23.5)
    # a video's sidecar fps does not override its container's rate
    write_video(tmp_path / "v.mp4")
    write_sidecar(tmp_path / "v.json", fps=12.0)
    outputs, _ = _ingest(tmp_path)
    assert {Path(c.clip_uri).name: c.fps for c in outputs}["v.mp4"] == 30.0


def _folder(root: Path, folder: str, frames: int = 4, **kw) -> list[Path]:
    from tests.helpers import frame_images, write_frames

    return write_frames(root / folder, frame_images(frames), **kw)


def test_bad_frame_folders_are_rejected_with_reason(tmp_path):
    import cv2

    paths = _folder(tmp_path, "corrupt", 5)
    paths[3].write_bytes(paths[3].read_bytes()[:200])  # truncated PNG
    paths = _folder(tmp_path, "corrupt_jpeg", 5, ext=".jpg")
    paths[1].write_bytes(paths[1].read_bytes()[:300])
    paths = _folder(tmp_path, "sizes", 4)
    cv2.imwrite(str(paths[2]), np.zeros((24, 32, 3), np.uint8))
    for p in _folder(tmp_path, "text", 3, ext=".jpg"):
        p.write_text("numbered, named .jpg, not an image\n")
    for p in _folder(tmp_path, "empty", 3):
        p.write_bytes(b"")
    _folder(tmp_path, "gap", 3)
    (tmp_path / "gap" / "frame_0000000003.png").rename(tmp_path / "gap" / "frame_0000000005.png")
    _folder(tmp_path, "dup", 3, name="f_{}")
    (tmp_path / "dup" / "f_2.png").rename(tmp_path / "dup" / "f_02.jpg")
    (tmp_path / "dup" / "f_3.png").rename(tmp_path / "dup" / "f_2.png")
    _folder(tmp_path, "cover", 3)
    (tmp_path / "cover" / "cover.jpg").write_bytes((tmp_path / "cover" / "frame_0000000001.png").read_bytes())
    _folder(tmp_path, "hands", 3)
    write_sidecar(tmp_path / "hands.json", hands=[hand_rows(3)])
    _folder(tmp_path, "depth", 3)
    write_depth(tmp_path / "depth.depth.npz", 4, (64, 48))
    write_sidecar(tmp_path / "depth.json", depth="depth.depth.npz")
    _folder(tmp_path, "bad_fps", 3)
    write_sidecar(tmp_path / "bad_fps.json", fps=0)
    outputs, rejects = _ingest(tmp_path)
    assert outputs == []
    expect = {
        "corrupt": "unreadable frame folder: frame_0000000004.png (frame 3) does not decode (PNG truncated or corrupt)",
        "corrupt_jpeg": "unreadable frame folder: frame_0000000002.jpg (frame 1) does not decode (JPEG truncated or corrupt)",
        "sizes": "unreadable frame folder: frames differ in size: frame_0000000003.png (frame 2) is 32x24, frame 0 is 64x48",
        "text": "unreadable frame folder: frame_0000000001.jpg (frame 0) is not a JPEG or PNG image",
        "empty": "unreadable frame folder: frame_0000000001.png (frame 0) is empty (0 bytes)",
        "gap": "frame numbering has a gap: 2 frame(s) missing between frame_0000000002.png and frame_0000000005.png; "
               "the frames of a folder must be numbered without gaps",
        "dup": "frame number 2 appears twice (f_02.jpg, f_2.png)",
        "cover": "image cover.jpg in the frame folder has no frame number; every image in it must be a numbered "
                 "frame (frame_0000000001.jpg ...)",
        "hands": "sidecar hands: frame 3 is past the frame folder's 3 frames",
        "depth": "sidecar depth has 4 frames but the frame folder has 3",
        "bad_fps": "sidecar bad_fps.json: fps: Input should be greater than 0",
    }
    assert rejects == expect


def test_a_frame_folder_over_max_frames_is_refused_before_decoding(tmp_path):
    paths = _folder(tmp_path, "long", 5)
    paths[4].write_bytes(b"never decoded")
    storage = Storage()
    stage = IngestStage(IngestConfig(max_frames=4), StageContext(storage=storage, input_root=str(tmp_path)))
    (reject,) = stage.process_batch(list_clips(str(tmp_path), storage)).rejects
    assert reject.stage == "ingest" and reject.reason == "frame folder has 5 frames; at most 4 allowed"
