"""Real recordings nobody here made (../shared/realdata, read in place, never copied): clips without
a sidecar and MCAP bags go through `h2a run`, which finishes and accounts for every one of them
with a reason the user can act on."""
import json

from tests.helpers import h2a_run


def _report(videos, out):
    code, _, err = h2a_run(videos, out)
    assert code == 0, err[-2000:]
    return json.loads((out / "report.json").read_text())


def test_real_unannotated_clips_go_the_pixel_path_and_say_why_not(realdata, tmp_path):
    """The co-tracker clips: three in which two hands already hold a backpack, a pillow, a teddy
    from the first frame (no approach, so no pre-contact frame), and one with no hand at all.
    The hand model finds the hands; every clip is accounted for with what the clip lacks."""
    videos = realdata / "co-tracker"
    report = _report(videos, tmp_path / "out")
    clips = sorted(p.name for p in videos.glob("*.mp4"))
    assert report["clips_total"] == len(clips) and report["samples"] == 0
    by_clip = {r["clip_uri"].rsplit("/", 1)[-1]: r for r in report["rejected"]}
    assert sorted(by_clip) == clips and report["stages"]["ingest"]["out"] == len(clips)
    assert by_clip["apple.mp4"]["stage"] == "keyframes"
    assert by_clip["apple.mp4"]["reason"] == "no hand in any of the 50 sampled frames"
    held_from_the_start = ("a clip that starts mid-grasp has no pre-contact frame",  # no closing seen
                           "the hand never left the contact region: it covers it in every frame from the start")
    for name in ("backpack.mp4", "pillow.mp4", "teddy.mp4"):
        r = by_clip[name]
        assert r["stage"] == "keyframes" and any(why in r["reason"] for why in held_from_the_start), r["reason"]


def _ingested(out):
    import pyarrow.parquet as pq
    return [row for p in sorted((out / "stages" / "ingest").glob("*.parquet"))
            for row in pq.read_table(p).to_pylist()]


def test_real_ros2_bags_without_images_are_rejected_at_ingest_saying_so(realdata, tmp_path):
    root = realdata / "rosbag2"
    bags = sorted(str(p) for p in root.rglob("*.mcap"))
    report = _report(root, tmp_path / "out")
    by_clip = {r["clip_uri"]: r for r in report["rejected"]}
    assert sorted(by_clip) == bags and report["samples"] == 0  # every file accounted for
    assert all(r["stage"] == "ingest" for r in by_clip.values())
    split = sorted(b for b in bags if "/wbag/" in b)
    assert len(split) == 5
    for b in bags:
        reason = by_clip[b]["reason"]
        if b in split[1:]:  # read with wbag_0.mcap: the 5 files are one recording
            assert reason.startswith(f"part {split.index(b) + 1} of the 5-file split bag wbag/") and "wbag_0.mcap" in reason
        else:  # zstd-chunked and uncompressed alike: read, no image topic
            assert reason.startswith("unusable MCAP recording: recording has no image topic (topics: "), reason


def test_real_foxglove_json_recording_is_ingested_then_stops_for_want_of_hands(realdata, tmp_path):
    root = realdata / "lichtblick"
    out = tmp_path / "out"
    report = _report(root, out)
    by_name = {r["clip_uri"].rsplit("/", 1)[-1]: r for r in report["rejected"]}
    assert "no image topic" in by_name["example_logs.mcap"]["reason"]
    (clip,) = _ingested(out)
    assert clip["clip_uri"].endswith("custom-camera-model.mcap") and clip["container"] == "mcap"
    assert (clip["num_frames"], clip["width"], clip["height"]) == (10, 520, 360)
    assert (clip["fx"], clip["fy"], clip["cx"], clip["cy"]) == (800.0, 800.0, 320.0, 240.0)  # CameraCalibration
    later = by_name["custom-camera-model.mcap"]  # a red "SAMPLE" stamp: nobody's hands in it
    assert later["stage"] != "ingest" and "hand" in later["reason"].lower()


HELD_FROM_THE_START = ("hrt1/task_26_crackerbox.mp4", "hrt1/task_33_hang_cap.mp4",
                       "hrt1/task_39_seasoning_on_omlette_v1.mp4", "hrt1/task_54_7s_close_fire_extinguisher_door.mp4",
                       "hrt1/task_57_rearrange_sugrabox_shelf.mp4")


def test_real_clips_that_start_mid_grasp_give_no_sample_and_say_why(realdata, tmp_path):
    """Real third-person clips (labelled by eye in tests/realdata_labels.json) in which the hand
    already holds the object in the first frame, then carries, shakes or sets it down: no frame
    shows the object before the hand reached it, so none may become a sample (two of them did,
    from a pre-contact frame in which the estimator had lost the hand and from a hand resting on
    the object to the end). Each is a reject with its stage and reason (some pass keyframes and
    end at the mask: no object region where the fingertips close)."""
    import shutil

    videos = tmp_path / "videos"
    videos.mkdir()
    for name in HELD_FROM_THE_START:
        shutil.copy(realdata / "videos" / name, videos / name.split("/")[-1])
    report = _report(videos, tmp_path / "out")
    assert report["clips_total"] == len(HELD_FROM_THE_START) and report["samples"] == 0
    by_clip = {r["clip_uri"].rsplit("/", 1)[-1]: r for r in report["rejected"]}
    assert sorted(by_clip) == sorted(n.split("/")[-1] for n in HELD_FROM_THE_START)
    assert all(r["stage"] in ("keyframes", "mask", "contact") and r["reason"] for r in by_clip.values())
