"""A folder of bad and hostile files beside one good clip, through the real `h2a run` command:
the run exits 0, every bad file ends as a reject row with a clear reason, the good clip's sample is
the same as when it runs alone, and paths that leave the input root are never opened."""
import json
import os
import shutil
from pathlib import Path

import pyarrow.parquet as pq

from tests.helpers import (dataset_rows, frame_images, h2a_run, hand_rows, write_depth, write_frames, write_sidecar,
                           write_video)

INTR = {"fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0}
# columns that depend on where the clip lies, not on what it holds
PLACE_COLUMNS = {"clip_uri", "sample_id"}


def _copy_clip(src_dir: Path, stem: str, dst_dir: Path) -> None:
    for f in src_dir.glob(f"{stem}.*"):
        if not f.name.endswith(".gt.json"):
            shutil.copy(f, dst_dir / f.name)


def _hostile_folder(root: Path, outside: Path) -> dict[str, str]:
    """Writes the bad files; returns {file name: words its reject reason must hold}."""
    expect = {}
    (root / "zero.mp4").write_bytes(b"")
    expect["zero.mp4"] = "empty file"
    (root / "text.mp4").write_text("not a video\n" * 50)
    expect["text.mp4"] = "unreadable video"
    write_video(root / "one_frame.mp4", frames=1)
    expect["one_frame.mp4"] = "1 frame"
    good = write_video(root / "_full.mp4", frames=12).read_bytes()
    (root / "_full.mp4").unlink()
    (root / "truncated.mp4").write_bytes(good[: len(good) // 3])
    expect["truncated.mp4"] = "unreadable video"
    (root / "codec.mp4").write_bytes(good.replace(b"avc1", b"qqq9"))
    expect["codec.mp4"] = "unreadable video"
    write_video(root / "corrupt_json.mp4")
    (root / "corrupt_json.json").write_text('{"intrinsics": {"fx": 1')
    expect["corrupt_json.mp4"] = "not valid JSON"
    write_video(root / "joints_20.mp4")
    write_sidecar(root / "joints_20.json", intrinsics=INTR, hands=[hand_rows(0, joints=20)])
    expect["joints_20.mp4"] = "21 joints"
    write_video(root / "joints_nan.mp4")
    (root / "joints_nan.json").write_text(
        '{"hands": [{"frame": 0, "side": "right", "joints_cam": ' + json.dumps([[0, 0, 0.5]] * 20)[:-1]
        + ', [NaN, 0, 0.5]], "joints_uv": ' + json.dumps([[1, 1]] * 21) + "}]}")
    expect["joints_nan.mp4"] = "NaN or inf"
    write_video(root / "depth_frames.mp4")
    write_depth(root / "depth_frames.depth.npz", 4, (64, 48))
    write_sidecar(root / "depth_frames.json", intrinsics=INTR, depth="depth_frames.depth.npz")
    expect["depth_frames.mp4"] = "4 frames but the video has 6"
    write_video(root / "depth_size.mp4")
    write_depth(root / "depth_size.depth.npz", 6, (32, 24))
    write_sidecar(root / "depth_size.json", intrinsics=INTR, depth="depth_size.depth.npz")
    expect["depth_size.mp4"] = "but the video is 64x48"
    write_video(root / "zero_fx.mp4")
    write_sidecar(root / "zero_fx.json", intrinsics=dict(INTR, fx=0.0))
    expect["zero_fx.mp4"] = "greater than 0"
    write_video(root / "negative_cy.mp4")
    write_sidecar(root / "negative_cy.json", intrinsics=dict(INTR, fy=-3.0))
    expect["negative_cy.mp4"] = "greater than 0"
    # Paths out of the root point at a FIFO: opening it would block the run, so a finished run
    # proves they were never read.
    fifo = outside / "trap.npz"
    os.mkfifo(fifo)
    write_video(root / "escape_relative.mp4")
    write_sidecar(root / "escape_relative.json", depth=os.path.relpath(fifo, root))
    expect["escape_relative.mp4"] = "leaves the input root"
    write_video(root / "escape_absolute.mp4")
    write_sidecar(root / "escape_absolute.json", depth=str(fifo))
    expect["escape_absolute.mp4"] = "leaves the input root"
    write_video(root / "passwd.mp4")
    write_sidecar(root / "passwd.json", depth="../../../../../../etc/passwd")
    expect["passwd.mp4"] = "leaves the input root"
    os.symlink(fifo, root / "link_out.mp4")
    expect["link_out.mp4"] = "symlink leaves the input root"
    with open(os.fsencode(str(root)) + b"/caf\xe9.mp4", "wb") as f:
        f.write(good)
    expect["caf"] = "not valid UTF-8"
    long_name = "l" * 200 + ".mp4"
    (root / long_name).write_bytes(b"")
    expect[long_name] = "empty file"
    expect.update(_hostile_frame_folders(root, fifo))
    return expect


def _hostile_frame_folders(root: Path, fifo: Path) -> dict[str, str]:
    """Folders of numbered frames that are each one bad clip."""
    import cv2
    import numpy as np

    expect = {}
    frames = write_frames(root / "ff_corrupt", frame_images(6))
    frames[3].write_bytes(frames[3].read_bytes()[:150])  # truncated in the middle of the clip
    expect["ff_corrupt"] = "frame_0000000004.png (frame 3) does not decode"
    frames = write_frames(root / "ff_sizes", frame_images(4), ext=".jpg")
    cv2.imwrite(str(frames[1]), np.zeros((24, 32, 3), np.uint8))
    expect["ff_sizes"] = "frames differ in size"
    for p in write_frames(root / "ff_not_images", frame_images(3), ext=".jpg"):  # numbered, named .jpg, text inside
        p.write_text("not an image\n")
    expect["ff_not_images"] = "not a JPEG or PNG image"
    for p in write_frames(root / "ff_empty", frame_images(3)):
        p.write_bytes(b"")
    expect["ff_empty"] = "is empty (0 bytes)"
    frames = write_frames(root / "ff_gap", frame_images(4))
    frames[2].unlink()
    expect["ff_gap"] = "frame numbering has a gap"
    write_frames(root / "ff_cover", frame_images(3))
    (root / "ff_cover" / "cover.png").write_bytes(b"")
    expect["ff_cover"] = "has no frame number"
    write_frames(root / "ff_hands", frame_images(3))
    write_sidecar(root / "ff_hands.json", hands=[hand_rows(3)])
    expect["ff_hands"] = "past the frame folder's 3 frames"
    # a frame linked to the FIFO outside the root, and a FIFO among the frames: never opened
    write_frames(root / "ff_link_out", frame_images(2))
    os.symlink(fifo, root / "ff_link_out" / "frame_0000000003.png")
    expect["ff_link_out"] = "symlink that leaves the input root"
    write_frames(root / "ff_fifo", frame_images(2))
    os.mkfifo(root / "ff_fifo" / "frame_0000000003.png")
    expect["ff_fifo"] = "not a regular file"
    # numbered files that are not images: not a frame folder, not a clip (not counted)
    (root / "ff_text_only").mkdir()
    for i in (1, 2, 3):
        (root / "ff_text_only" / f"frame_{i:010d}.txt").write_text("x")
    return expect


def _content(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in PLACE_COLUMNS} for r in rows]


def test_bad_and_hostile_files_become_rejects_and_leave_the_good_clip_alone(synth_clips, tmp_path):
    alone, mixed, outside = tmp_path / "alone", tmp_path / "mixed", tmp_path / "outside"
    for d in (alone, mixed, outside):
        d.mkdir()
    _copy_clip(synth_clips, "clip_0000", alone)
    _copy_clip(synth_clips, "clip_0000", mixed)
    expect = _hostile_folder(mixed, outside)

    code, _, err = h2a_run(alone, tmp_path / "out_alone")
    assert code == 0, err[-2000:]
    code, out, err = h2a_run(mixed, tmp_path / "out_mixed")
    assert code == 0, err[-2000:]
    assert "Traceback" not in out + err

    report = json.loads((tmp_path / "out_mixed" / "report.json").read_text())
    reasons = {}
    for r in report["rejected"]:
        reasons.setdefault(Path(r["clip_uri"]).name, []).append(r["reason"])
    for name, words in expect.items():
        got = [reason for file, rs in reasons.items() if file.startswith(name) for reason in rs]
        assert any(words in reason for reason in got), (name, got)
    assert report["clips_total"] == len(expect) + 1
    assert report["samples"] >= 1

    # the good clip's sample is what it is alone; the rejects are kept as Parquet too
    good = [r for r in dataset_rows(tmp_path / "out_mixed") if r["clip_uri"].endswith("clip_0000.mp4")]
    assert _content(good) == _content(dataset_rows(tmp_path / "out_alone"))
    kept = [row for f in (tmp_path / "out_mixed" / "rejects").rglob("*.parquet") for row in pq.read_table(f).to_pylist()]
    assert len(kept) == len(report["rejected"])
    assert all(row["stage"] and row["reason"] for row in kept)


def test_the_same_clip_under_two_names_is_curated_once(synth_clips, tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    _copy_clip(synth_clips, "clip_0000", videos)
    for suffix in (".mp4", ".json"):
        shutil.copy(videos / f"clip_0000{suffix}", videos / f"copy_of_0000{suffix}")
    # the same video with another sidecar is another clip
    shutil.copy(videos / "clip_0000.mp4", videos / "renarrated.mp4")
    sidecar = json.loads((videos / "clip_0000.json").read_text())
    (videos / "renarrated.json").write_text(json.dumps({**sidecar, "instruction": "lift it"}))
    code, _, err = h2a_run(videos, tmp_path / "out")
    assert code == 0, err[-2000:]
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["clips_total"] == 3 and report["samples"] == 2
    assert [(Path(r["clip_uri"]).name, r["stage"], r["reason"]) for r in report["rejected"]] == [
        ("copy_of_0000.mp4", "ingest", "the same bytes as clip_0000.mp4 (curated once, there)")]
    assert sorted(r["instruction"] for r in dataset_rows(tmp_path / "out")) == sorted([sidecar["instruction"], "lift it"])


def test_frames_too_large_or_too_many_are_refused_before_decoding(tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    write_video(videos / "wide.mp4", frames=4, size=(640, 480))
    write_video(videos / "long.mp4", frames=90)
    code, _, err = h2a_run(videos, tmp_path / "out", "--set", "ingest.max_pixels=100000", "--set", "ingest.max_frames=40")
    assert code == 0, err[-2000:]
    reasons = {Path(r["clip_uri"]).name: r["reason"]
               for r in json.loads((tmp_path / "out" / "report.json").read_text())["rejected"]}
    assert reasons["wide.mp4"] == ("video refused: frames of 640x480 (0.3 Mpx) exceed ingest.max_pixels (0.1 Mpx); "
                                   "not decoded")
    assert reasons["long.mp4"] == ("video refused: the container declares 90 frames; at most 40 allowed "
                                   "(ingest.max_frames); not decoded")


def _reencode_variable_rate(src: Path, dst: Path) -> int:
    """``src`` re-encoded with frame intervals alternating 20 and 47 ms (a phone's variable frame
    rate); returns the frame count."""
    import av
    from fractions import Fraction

    from human2afford.media import iter_frames, probe_video

    frames = [rgb for _, rgb in iter_frames(str(src), range(probe_video(str(src)).num_frames))]
    h, w = frames[0].shape[:2]
    with av.open(str(dst), "w") as out:
        stream = out.add_stream("libx264", rate=30)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.codec_context.time_base = stream.time_base = Fraction(1, 1000)
        stream.options = {"bf": "0"}
        pts = 0
        for i, rgb in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            frame.pts, frame.time_base = pts, Fraction(1, 1000)
            pts += 20 if i % 2 else 47
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return len(frames)


def test_a_variable_frame_rate_clip_is_read_frame_by_frame(synth_clips, tmp_path):
    """Every frame is one index whatever its timestamp: the sidecar's per-frame hands still fit."""
    from human2afford.media import probe_video

    videos = tmp_path / "videos"
    videos.mkdir()
    _copy_clip(synth_clips, "clip_0000", videos)
    n = _reencode_variable_rate(synth_clips / "clip_0000.mp4", videos / "clip_0000.mp4")
    assert probe_video(str(videos / "clip_0000.mp4")).num_frames == n
    code, _, err = h2a_run(videos, tmp_path / "out")
    assert code == 0, err[-2000:]
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["samples"] == 1 and report["rejected"] == []
