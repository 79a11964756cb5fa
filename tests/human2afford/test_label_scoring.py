"""`h2a score OUT --labels LABELS`: scoring a run against by-eye labels (figures worked out by hand)."""
import json
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from human2afford.label_scoring import (Labels, LabelScoreError, clip_key, load_labels, match_rows,
                                        normalise_uri, score_labels, score_run)

BOX_A, BOX_D = [100, 100, 200, 200], [100, 100, 120, 120]
BOX_E0, BOX_E1 = [0, 0, 100, 100], [200, 0, 300, 100]
LABELS = {
    "format": "h2a-labels/1",
    "root": "../clips",
    "clips": {
        # found: frame 44 in [40, 46], right hand, point in the box
        "videos/a/found.mp4": {"kind": "grasp", "fps": 30, "frames": 100, "events": [
            {"contact_window": [40, 46], "hand": "right", "box_frame": 30, "box": BOX_A, "object": "mug"}]},
        # the row is the right hand's, the event the left's
        "videos/b/wronghand.mp4": {"kind": "grasp", "events": [
            {"contact_window": [20, 25], "hand": "left", "box": [0, 0, 50, 50]}]},
        # the row (frame 50) is outside the window: a false sample and a missed event
        "videos/c/outside.mp4": {"kind": "grasp", "events": [{"contact_window": [30, 35], "hand": "any"}]},
        # matched, but the point (130, 110) is outside the box
        "videos/d/box.mp4": {"kind": "grasp", "events": [
            {"contact_window": [10, 12], "hand": "right", "box": BOX_D}]},
        # two overlapping windows; the rows come in swapped order (19 first): the nearer centre of
        # both rows is e0's (15), but one to one, 12 -> e0 and 19 -> e1
        "videos/e/two.mp4": {"kind": "grasp", "events": [
            {"contact_window": [10, 20], "hand": "any", "box": BOX_E0},
            {"contact_window": [18, 30], "hand": "any", "box": BOX_E1}]},
        "videos/f/none.mp4": {"kind": "no-event", "events": [], "note": "hold from f0"},
        "videos/g/absent.mp4": {"kind": "grasp", "events": [{"contact_window": [5, 9], "hand": "right"}]},
        "videos/h/rejected.mp4": {"kind": "grasp", "events": [{"contact_window": [50, 55], "hand": "right"}]},
    },
}
# sample_id, clip_uri, contact_frame, hand_side, contact_uv, confidence
ROWS = [
    ("a1", "/data/videos/a/found.mp4", 44, "right", [150, 150], 0.9),
    ("b1", "/data/videos/b/wronghand.mp4", 22, "right", [10, 10], 0.8),
    ("c1", "/data/videos/c/outside.mp4", 50, "left", [1, 1], 0.6),
    ("d1", "/data//videos/d/./box.mp4", 11, "right", [130, 110], 0.75),
    ("e19", "s3://bucket/x/videos/e/two.mp4", 19, "left", [250, 50], 0.95),
    ("e12", "s3://bucket/x/videos/e/two.mp4", 12, "right", [50, 50], 0.85),
    ("f1", "/data/videos/f/none.mp4", 5, "right", [1, 1], 0.2),
    ("u1", "/data/videos/a/notfound.mp4", 44, "right", [150, 150], 0.5),  # no label
]
REJECTED = [{"clip_uri": "/data/videos/h/rejected.mp4", "stage": "keyframes", "reason": "no pre-contact frame"},
            {"clip_uri": "/data/videos/z/other.mp4", "stage": "ingest", "reason": "unreadable"}]


def write_run(out: Path, rows=ROWS, confidence=True, rejected=REJECTED) -> Path:
    (out / "dataset").mkdir(parents=True)
    cols = {"sample_id": [r[0] for r in rows], "clip_uri": [r[1] for r in rows],
            "pre_contact_frame": pa.array([max(r[2] - 10, 0) for r in rows], pa.int32()),
            "contact_frame": pa.array([r[2] for r in rows], pa.int32()),
            "hand_side": [r[3] for r in rows],
            "contact_uv": pa.array([r[4] for r in rows], pa.list_(pa.float32(), 2))}
    if confidence:
        cols["confidence"] = pa.array([r[5] for r in rows], pa.float32())
    table = pa.table(cols)
    half = len(rows) // 2  # two shards
    pq.write_table(table.slice(0, half), out / "dataset" / "part-00000.parquet")
    pq.write_table(table.slice(half), out / "dataset" / "part-00001.parquet")
    (out / "report.json").write_text(json.dumps({"clips_total": 9, "rejected": rejected}))
    return out


def write_labels(path: Path, labels=LABELS) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(labels))
    return path


@pytest.fixture
def scored(tmp_path):
    out = write_run(tmp_path / "out")
    labels = write_labels(tmp_path / "labels" / "labels.json")
    return score_run(out, labels), tmp_path


def by_clip(report):
    return {d["clip"].split("/")[1]: d for d in report["details"]}


def test_overall_figures(scored):
    r, tmp = scored
    assert r["root"] == str(tmp / "clips")  # relative to the labels file's folder
    assert (r["clips"], r["clips_in_run"]) == (8, 7)
    assert (r["events"], r["found"], r["recall"]) == (8, 3, 3 / 8)  # a, e0, e1
    assert (r["samples"], r["true_samples"], r["false_samples"]) == (7, 3, 4)  # b1 c1 d1 f1 false
    assert r["precision"] == 3 / 7
    assert r["samples_on_no_event_clips"] == 1
    assert r["matched_samples"] == 4  # a1 d1 e12 e19
    assert (r["frame_err_window_median"], r["frame_err_window_max"]) == (0.0, 0.0)
    # to the centres: a1 |44-43| = 1, d1 |11-11| = 0, e12 |12-15| = 3, e19 |19-24| = 5
    assert (r["frame_err_center_median"], r["frame_err_center_max"]) == (2.0, 5.0)
    assert r["point_in_box_rate"] == 3 / 4  # d1 outside
    assert (r["unlabelled_rows"], r["unlabelled_clips"]) == (1, ["/data/videos/a/notfound.mp4"])
    assert r["clips_not_in_run"] == ["videos/g/absent.mp4"]
    assert r["rejects"] == 1  # the unlabelled clip's reject is not counted
    assert r["report_json"] is True


def test_per_clip_details(scored):
    d = by_clip(scored[0])
    a = d["a"]
    assert (a["events"], a["found"], a["samples"], a["false_samples"], a["recall"], a["precision"]) == (1, 1, 1, 0, 1.0, 1.0)
    assert a["event_details"][0]["sample_id"] == "a1" and a["event_details"][0]["in_box"] is True
    b = d["b"]
    assert (b["found"], b["samples"], b["false_samples"], b["matched_samples"]) == (0, 1, 1, 0)
    assert b["rows"][0]["why"] == "wrong hand (right)"
    assert b["event_details"][0]["why"] == "the sample in the window is the right hand's"
    c = d["c"]
    assert (c["found"], c["false_samples"]) == (0, 1)
    assert c["rows"][0]["why"] == "contact frame 50 in no event's window"
    assert c["event_details"][0]["why"] == "nearest sample at frame 50"
    dd = d["d"]
    assert (dd["found"], dd["samples"], dd["false_samples"], dd["matched_samples"]) == (0, 1, 1, 1)
    assert dd["rows"][0]["in_box"] is False and dd["rows"][0]["why"] == "point outside the box"
    assert dd["point_in_box_rate"] == 0.0 and dd["frame_err_center_max"] == 0.0
    e = d["e"]
    assert (e["events"], e["found"], e["samples"], e["false_samples"]) == (2, 2, 2, 0)
    assert [ev["sample_id"] for ev in e["event_details"]] == ["e12", "e19"]
    assert (e["frame_err_center_median"], e["frame_err_center_max"]) == (4.0, 5.0)
    f = d["f"]
    assert (f["kind"], f["events"], f["samples"], f["false_samples"], f["precision"], f["recall"]) == \
        ("no-event", 0, 1, 1, 0.0, None)
    assert f["rows"][0]["why"] == "no-event clip"
    g = d["g"]
    assert (g["in_run"], g["samples"], g["found"], g["rejects"]) == (False, 0, 0, [])
    h = d["h"]
    assert h["in_run"] is True and h["samples"] == 0 and h["precision"] is None
    assert h["rejects"] == [{"clip_uri": "/data/videos/h/rejected.mp4", "stage": "keyframes",
                             "reason": "no pre-contact frame"}]
    assert h["event_details"][0]["why"] == "no sample (see the rejects)"


def test_confidence_table(scored):
    table = {c["threshold"]: c for c in scored[0]["by_confidence"]}
    assert list(table) == [0.0, 0.3, 0.5, 0.7, 0.9]
    got = {t: (c["samples"], c["true_samples"], c["precision"], c["found"], c["recall"]) for t, c in table.items()}
    assert got == {
        0.0: (7, 3, 3 / 7, 3, 3 / 8),
        0.3: (6, 3, 3 / 6, 3, 3 / 8),  # f1 (0.2, false) cut: precision rises
        0.5: (6, 3, 3 / 6, 3, 3 / 8),
        0.7: (5, 3, 3 / 5, 3, 3 / 8),  # c1 (0.6, false) cut
        # a1 (0.9 as float32: kept) and e19 (re-matched to e1, whose box holds its point)
        0.9: (2, 2, 1.0, 2, 2 / 8),
    }


def test_no_confidence_column_and_no_report(tmp_path):
    out = write_run(tmp_path / "out", confidence=False)
    (out / "report.json").unlink()
    r = score_run(out, write_labels(tmp_path / "labels.json"))
    assert r["by_confidence"] is None and r["report_json"] is False
    assert r["clips_not_in_run"] == ["videos/g/absent.mp4", "videos/h/rejected.mp4"]
    assert (r["samples"], r["true_samples"], r["found"]) == (7, 3, 3)


def test_frame_tolerance_and_box_margin():
    labels = Labels.model_validate({"format": "h2a-labels/1", "clips": {"k.mp4": {"kind": "grasp", "events": [
        {"contact_window": [30, 35], "hand": "right", "box": [100, 100, 120, 120]}]}}})
    rows = [{"sample_id": "k1", "clip_uri": "/v/k.mp4", "contact_frame": 38, "hand_side": "right",
             "contact_uv": [123.0, 110.0]}]
    assert score_labels(rows, labels, frame_tolerance=2)["matched_samples"] == 0
    r = score_labels(rows, labels, frame_tolerance=3)
    assert (r["matched_samples"], r["found"], r["false_samples"]) == (1, 0, 1)
    assert (r["frame_err_window_max"], r["frame_err_center_max"]) == (3.0, 5.5)  # 38 - 35; 38 - 32.5
    r = score_labels(rows, labels, frame_tolerance=3, box_margin=3)
    assert (r["found"], r["true_samples"], r["precision"], r["point_in_box_rate"]) == (1, 1, 1.0, 1.0)


def test_matching_is_one_to_one_and_maximal():
    events = Labels.model_validate({"format": "h2a-labels/1", "clips": {"x.mp4": {"kind": "grasp", "events": [
        {"contact_window": [10, 20], "hand": "any"}, {"contact_window": [15, 25], "hand": "right"}]}}}).clips["x.mp4"].events
    rows = [{"contact_frame": 16, "hand_side": "right", "contact_uv": None},
            {"contact_frame": 17, "hand_side": "left", "contact_uv": None}]
    # taking rows in order, the right hand's 16 would take e0 (nearer its centre 15) and leave the
    # left hand's 17 nothing; the maximum matching gives both
    assert match_rows(rows, events) == {0: 1, 1: 0}


def test_matching_prefers_the_row_in_the_box():
    labels = Labels.model_validate({"format": "h2a-labels/1", "clips": {"x.mp4": {"kind": "grasp", "events": [
        {"contact_window": [10, 20], "hand": "any", "box": [0, 0, 10, 10]}]}}})
    rows = [{"sample_id": "near", "clip_uri": "x.mp4", "contact_frame": 15, "hand_side": "left", "contact_uv": [50, 50]},
            {"sample_id": "inbox", "clip_uri": "x.mp4", "contact_frame": 19, "hand_side": "left", "contact_uv": [5, 5]}]
    r = score_labels(rows, labels)
    d = r["details"][0]
    assert (r["found"], r["true_samples"], r["false_samples"]) == (1, 1, 1)
    assert d["event_details"][0]["sample_id"] == "inbox"
    assert {x["sample_id"]: x["why"] for x in d["rows"]} == {"near": "its event went to a better sample", "inbox": None}


def test_uri_normalisation_and_longest_key():
    assert normalise_uri("s3://B/a//b/./c.mp4?x=1") == "s3://B/a/b/c.mp4"
    assert normalise_uri("C:\\v\\c.mp4") == "C:/v/c.mp4"
    keys = ["videos/a/c.mp4", "a/c.mp4", "c.mp4"]  # longest first
    assert clip_key("/d/videos/a/c.mp4", keys) == "videos/a/c.mp4"
    assert clip_key("s3://b/x/a/c.mp4", keys) == "a/c.mp4"
    assert clip_key("c.mp4", keys) == "c.mp4"
    assert clip_key("/d/xc.mp4", keys) is None


@pytest.mark.parametrize("labels, expect", [
    ({"format": "h2a-labels/2", "clips": {}}, "format: Input should be 'h2a-labels/1'"),
    ({"format": "h2a-labels/1", "clips": {"v.mp4": {"kind": "grasp", "events": [
        {"contact_window": [5, 9], "hand": "both"}]}}}, "clips.v.mp4.events.0.hand"),
    ({"format": "h2a-labels/1", "clips": {"v.mp4": {"kind": "grasp", "events": [
        {"contact_window": [9, 5], "hand": "left"}]}}}, "0 <= first <= last"),
    ({"format": "h2a-labels/1", "clips": {"v.mp4": {"kind": "no-event", "events": [
        {"contact_window": [5, 9], "hand": "left"}]}}}, "a no-event clip has no events"),
    ({"format": "h2a-labels/1", "clips": {"v.mp4": {"kind": "grasp", "hnad": "left"}}}, "clips.v.mp4.hnad"),
    ({"format": "h2a-labels/1", "clips": {"../v.mp4": {"kind": "grasp"}}}, "relative to root"),
])
def test_bad_labels_are_one_line_errors(tmp_path, labels, expect):
    path = write_labels(tmp_path / "l.json", labels)
    with pytest.raises(LabelScoreError) as e:
        load_labels(path)
    assert expect in str(e.value) and "\n" not in str(e.value)


def h2a(*args):
    exe = Path(sys.executable).with_name("h2a")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "human2afford.cli"]
    proc = subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True, timeout=300)
    return proc.returncode, proc.stdout, proc.stderr


def test_cli_end_to_end(tmp_path):
    out = write_run(tmp_path / "out")
    labels = write_labels(tmp_path / "labels" / "labels.json")
    code, stdout, err = h2a("score", out, "--labels", labels, "--json", tmp_path / "s.json")
    assert code == 0, err
    r = json.loads((tmp_path / "s.json").read_text())
    assert (r["events"], r["found"], r["samples"], r["true_samples"], r["false_samples"]) == (8, 3, 7, 3, 4)
    assert (r["precision"], r["recall"], r["samples_on_no_event_clips"]) == (3 / 7, 3 / 8, 1)
    assert [c["precision"] for c in r["by_confidence"]] == [3 / 7, 0.5, 0.5, 0.6, 1.0]
    lines = stdout.splitlines()
    assert any(line.startswith("videos/a/found.mp4") and line.split()[1:6] == ["grasp", "1", "1", "1", "0"]
               for line in lines)
    assert any(line.startswith("videos/g/absent.mp4") and "not in the run" in line for line in lines)
    assert "    rejected at keyframes: no pre-contact frame" in lines
    assert any(line.startswith("overall:") and "recall 0.375" in line for line in lines)
    code, _, err = h2a("score", out, "--labels", labels, "--frame-tolerance", "15", "--json", tmp_path / "t.json")
    assert code == 0 and json.loads((tmp_path / "t.json").read_text())["matched_samples"] == 5  # + c1 (50 vs 35)


def test_cli_bad_labels_exit_2(tmp_path):
    out = write_run(tmp_path / "out")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    code, _, err = h2a("score", out, "--labels", bad)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "cannot read JSON" in err
    assert "Traceback" not in err
    wrong = write_labels(tmp_path / "wrong.json", {"format": "h2a-labels/2", "clips": {}})
    code, _, err = h2a("score", out, "--labels", wrong)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "not h2a-labels/1: format" in err
    code, _, err = h2a("score", out, "--labels", wrong, "--videos", tmp_path)  # one or the other
    assert code == 2 and "not allowed with argument" in err
    code, _, err = h2a("score", out, "--videos", tmp_path, "--box-margin", "3")
    assert code == 2 and err.strip() == "h2a: error: --frame-tolerance and --box-margin go with --labels"
