"""Listing ``--videos``: clip files, and folders of numbered frames each listed as one clip
(human2afford/frame_folders.py), locally and on S3."""
import os
from pathlib import Path

import numpy as np

from human2afford.inputs import list_clips
from human2afford.storage import Storage, StorageOptions
from stages.ingest import clip_id_for
from tests.helpers import frame_images, upload_tree, write_frames, write_video


def _names(refs, root: Path) -> list[str]:
    return [os.path.relpath(r.clip_uri, root) + ("/" if r.clip_uri.endswith("/") else "") for r in refs]


def _tree(root: Path) -> None:
    """Videos, frame folders and folders that are not clips."""
    root.mkdir(exist_ok=True)
    write_video(root / "a.mp4")
    write_frames(root / "P01_01", frame_images(4))  # EPIC-KITCHENS: frame_0000000001.png ...
    write_frames(root / "P01_01" / "sub", frame_images(3))  # inside a frame folder: not searched
    write_video(root / "P01_01" / "sub" / "hidden_in_frames.mp4")
    (root / "P01_01" / "notes.txt").write_text("not a frame")  # non-images in a frame folder: not part of it
    write_frames(root / "deep" / "er" / "jpegs", frame_images(3), ext=".JPG", name="{:05d}", start=0)
    write_video(root / "deep" / "b.mp4", frames=7)  # other bytes than a.mp4 (the same bytes are one clip)
    write_frames(root / "one", frame_images(1))  # one picture is not a clip
    write_frames(root / "photos", frame_images(2), name="holiday")  # no numbers: not frames
    (root / "numbered_text").mkdir()
    for i in (1, 2, 3):
        (root / "numbered_text" / f"frame_{i:010d}.txt").write_text("x")  # numbered, but no images
    write_frames(root / "with_video", frame_images(2))
    write_video(root / "with_video" / "c.mp4", frames=8)  # a folder holding a clip is a folder of clips


def test_a_frame_folder_is_one_clip_among_videos(tmp_path):
    _tree(tmp_path)
    refs = list_clips(str(tmp_path), Storage())
    assert _names(refs, tmp_path) == ["P01_01/", "a.mp4", "deep/b.mp4", "deep/er/jpegs/", "with_video/c.mp4"]
    assert all(r.listing_issue is None and r.input_root == str(tmp_path) for r in refs)
    folder = refs[0]
    frames = sorted((tmp_path / "P01_01").glob("frame_*.png"))
    assert folder.size == sum(p.stat().st_size for p in frames)  # its frames', nothing else's
    assert folder.mtime_ns == max(p.stat().st_mtime_ns for p in frames)


def test_videos_pointing_at_a_frame_folder_is_that_one_clip(tmp_path):
    write_frames(tmp_path / "P01_01", frame_images(3))
    (ref,) = list_clips(str(tmp_path / "P01_01"), Storage())
    assert ref.clip_uri == str(tmp_path / "P01_01") + "/" and ref.input_root == str(tmp_path)  # its sidecar lies there


def test_a_changed_frame_recurates_the_folder_and_its_id_is_deterministic(tmp_path):
    from human2afford.dag import make_shards

    paths = write_frames(tmp_path / "clip", frame_images(5))
    storage = Storage()
    (before,) = list_clips(str(tmp_path), storage)
    (again,) = list_clips(str(tmp_path), storage)
    assert before == again and clip_id_for(before) == clip_id_for(again)
    st = paths[2].stat()
    os.utime(paths[2], ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # one frame rewritten (same size)
    (touched,) = list_clips(str(tmp_path), storage)
    assert touched.mtime_ns == st.st_mtime_ns + 10**9 and touched.size == before.size
    shard = lambda ref: make_shards([ref], 1)[0].shard_id  # noqa: E731
    assert shard(touched) != shard(before)  # resume: the shard key changes, the clip is curated again
    write_frames(tmp_path / "clip", frame_images(1, seed=9), start=6)  # one more frame
    (grown,) = list_clips(str(tmp_path), storage)
    assert grown.size > before.size and clip_id_for(grown) != clip_id_for(before)
    # a folder's id is not that of a file of the same name and size
    assert clip_id_for(grown) != clip_id_for(grown.model_copy(update={"clip_uri": grown.clip_uri.rstrip("/")}))


def test_a_frame_symlinked_out_of_the_root_makes_the_folder_unreadable(tmp_path):
    outside = tmp_path / "outside"
    (secret,) = write_frames(outside, frame_images(1), start=3)
    root = tmp_path / "root"
    write_frames(root / "clip", frame_images(2))
    os.symlink(secret, root / "clip" / "frame_0000000003.png")
    write_frames(root / "inside", frame_images(2))
    os.symlink(root / "inside" / "frame_0000000002.png", root / "inside" / "frame_0000000003.png")  # stays in: fine
    os.symlink(outside, root / "linked_folder")  # a symlinked folder is not followed, as before
    refs = {Path(r.clip_uri).name: r for r in list_clips(str(root), Storage())}
    assert sorted(refs) == ["clip", "inside"]
    assert refs["clip"].listing_issue == "frame frame_0000000003.png is a symlink that leaves the input root; not followed"
    assert refs["inside"].listing_issue is None


def test_frame_folders_are_listed_from_s3(s3_server, tmp_path):
    """The same tree through a real S3 server: the same clips, folders with a trailing '/', sizes
    from the frames; ingest reads the folder's frames back from S3."""
    from human2afford.config import IngestConfig
    from human2afford.frames import frame_source
    from stages.base import StageContext
    from stages.ingest import IngestStage

    endpoint, *_ = s3_server
    local = tmp_path / "tree"
    _tree(local)
    upload_tree(local, "s3://bucket/frames_tree", endpoint)
    storage = Storage(StorageOptions(s3_endpoint=endpoint))
    refs = list_clips("s3://bucket/frames_tree", storage)
    uris = [r.clip_uri[len("s3://bucket/frames_tree/"):] for r in refs]
    assert uris == ["P01_01/", "a.mp4", "deep/b.mp4", "deep/er/jpegs/", "with_video/c.mp4"]
    assert refs[0].size == list_clips(str(local), Storage())[0].size and refs[0].mtime_ns > 0
    (ref,) = list_clips("s3://bucket/frames_tree/P01_01", storage)  # --videos naming the folder
    assert ref.clip_uri == "s3://bucket/frames_tree/P01_01/" and ref.input_root == "s3://bucket/frames_tree"

    stage = IngestStage(IngestConfig(), StageContext(storage=storage, input_root="s3://bucket/frames_tree"))
    stage.setup()
    result = stage.process_batch([r for r in refs if r.clip_uri.endswith("/")])
    assert result.rejects == []
    clip, jpegs = result.outputs
    assert (clip.container, clip.num_frames, clip.width, clip.height) == ("frames", 4, 64, 48)
    assert clip.recording_uris[0] == "s3://bucket/frames_tree/P01_01/frame_0000000001.png"
    (i, rgb), = frame_source(clip.container).rgb(storage.open_input, clip, [3])
    assert i == 3 and np.array_equal(rgb, frame_images(4)[3])
    assert jpegs.num_frames == 3 and jpegs.recording_uris[-1].endswith("/00002.JPG")
