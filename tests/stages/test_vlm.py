"""The vlm keyframes verifier against a local OpenAI-compatible server (127.0.0.1, started here)
that answers, fails, stalls and talks nonsense on command; the cache on a second run."""
from __future__ import annotations

import json
import threading
import time
from types import SimpleNamespace
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from human2afford.config import ConfigError, load_config
from human2afford.dag import STAGES
from stages.keyframes import KeyframesStage
from stages.models import check_backends
from stages.vlm import VlmVerdict, parse_answer, VlmError
from tests.stages.chain import CLIPS, mutate, run_stage

KEY = "sk-test-DO-NOT-LEAK-0123"
YES = {"contact": True, "pre_contact_free": True, "action": "pick up", "object_category": "mug",
       "instruction": "pick up the mug", "reason": "the hand holds the mug"}
NO = {**YES, "contact": False, "reason": "the hand passes by"}


class FakeVlmServer:
    """Speaks POST /v1/chat/completions. ``script``: what to do for the next requests (popped in
    order; "ok" once it is empty): "ok", "no", "500", "slow", "garbage", "badjson"."""

    def __init__(self):
        self.script: list = []
        self.default = "ok"
        self.requests: list[dict] = []
        self.auth: list[str | None] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                server.requests.append(body)
                server.auth.append(self.headers.get("Authorization"))
                mode = server.script.pop(0) if server.script else server.default
                if mode in ("500", "400", "401", "429"):
                    self.send_error(int(mode), "refused")
                    return
                if callable(mode):  # answers from what it was asked
                    mode = json.dumps(mode(body))
                if mode == "slow":
                    time.sleep(1.5)
                content = {"ok": json.dumps(YES), "slow": json.dumps(YES), "no": json.dumps(NO),
                           "garbage": "I think it is a mug!", "badjson": json.dumps({"contact": "maybe"})}.get(mode, mode)
                data = json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}]}).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                try:
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):  # the client timed out first
                    pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()


@pytest.fixture
def server():
    s = FakeVlmServer()
    yield s
    s.close()


def _vlm(server, tmp_path, **extra):
    return {"endpoint": server.url, "model": "test-vl", "api_key_env": "H2A_TEST_VLM_KEY", "timeout_s": 0.5,
            "retries": 4, "backoff_s": 0.01, "cache_dir": str(tmp_path / "cache"), **extra}


def _run(chain, server, tmp_path, monkeypatch, backend="pixels", **extra):
    from human2afford.config import VlmConfig

    monkeypatch.setenv("H2A_TEST_VLM_KEY", KEY)
    return run_stage(KeyframesStage, chain.context, chain_no_depth_inputs(chain), backend=backend, verifier="vlm",
                     vlm=VlmConfig(**_vlm(server, tmp_path, **extra)))


def chain_no_depth_inputs(chain):
    return chain.input_of("keyframes")


def test_answers_are_validated():
    assert parse_answer(json.dumps({"choices": [{"message": {"content": "```json\n" + json.dumps(YES) + "\n```"}}]}).encode()) == VlmVerdict(**YES)
    for bad in (b"not json", json.dumps({"choices": []}).encode(),
                json.dumps({"choices": [{"message": {"content": json.dumps({"contact": "maybe"})}}]}).encode()):
        with pytest.raises(VlmError, match="malformed answer"):
            parse_answer(bad)


def test_kept_events_and_the_cache_on_a_second_run(chain_no_depth, server, tmp_path, monkeypatch):
    first = _run(chain_no_depth, server, tmp_path, monkeypatch)
    assert first.rejects == [] and len(first.outputs) >= CLIPS
    asked = len(server.requests)
    assert asked == len(first.outputs)  # one request per candidate event kept
    req = server.requests[0]
    assert req["model"] == "test-vl" and [c["type"] for c in req["messages"][1]["content"]] == ["text", "image_url", "image_url"]
    assert req["messages"][1]["content"][1]["image_url"]["url"].startswith("data:image/png;base64,")
    assert set(server.auth) == {f"Bearer {KEY}"}
    again = _run(chain_no_depth, server, tmp_path, monkeypatch)
    assert len(server.requests) == asked  # the resumed run asked nothing
    assert [o.event_id for o in again.outputs] == [o.event_id for o in first.outputs]
    # the clip description comes with the verdict, from the cache
    from stages.keyframes import PixelEvent
    from stages.vlm import VlmVerifier
    from human2afford.config import KeyframesConfig, VlmConfig

    verifier = VlmVerifier(KeyframesConfig(verifier="vlm", vlm=VlmConfig(**_vlm(server, tmp_path))))
    (clip,) = [c for c in chain_no_depth.input_of("keyframes") if c.clip_id == first.outputs[0].clip_id]
    event = PixelEvent(first.outputs[0].hand_side, first.outputs[0].contact_frame, None, first.outputs[0].pre_contact_frame)
    assert verifier.description(clip, event) == {"action": "pick up", "object_category": "mug", "instruction": "pick up the mug"}
    assert len(server.requests) == asked
    cached = "".join(p.read_text() for p in (tmp_path / "cache").iterdir())
    assert KEY not in cached and "sk-test" not in cached  # the key goes nowhere but the header


def test_a_no_from_the_vlm_rejects_the_event(chain_no_depth, server, tmp_path, monkeypatch):
    server.script = ["no"] * 20
    result = _run(chain_no_depth, server, tmp_path, monkeypatch)
    assert result.outputs == [] and len(result.rejects) == CLIPS
    # a clip's reject names its first dropped candidate: the VLM's, or a pixel check's that came first
    vlm = [r for r in result.rejects if r.reason.startswith("vlm: no contact at frame")]
    assert len(vlm) >= CLIPS - 1 and all("(the hand passes by)" in r.reason for r in vlm)


def test_errors_timeouts_and_nonsense_are_retried(chain_no_depth, server, tmp_path, monkeypatch):
    server.script = ["500", "slow", "garbage", "badjson"]  # the first event's first four tries
    result = _run(chain_no_depth, server, tmp_path, monkeypatch)
    assert result.rejects == [] and len(result.outputs) >= CLIPS  # no clip lost
    assert len(server.requests) == len(result.outputs) + 4


def test_a_dead_server_keeps_or_rejects_as_configured(chain_no_depth, server, tmp_path, monkeypatch):
    server.script = ["500"] * 100
    kept = _run(chain_no_depth, server, tmp_path, monkeypatch, retries=1)
    assert kept.rejects == [] and len(kept.outputs) >= CLIPS  # on_failure=keep: the pixel evidence stands
    rejected = _run(chain_no_depth, server, tmp_path, monkeypatch, retries=1, on_failure="reject")
    dead = [r for r in rejected.rejects if r.reason == "vlm verifier unavailable: 2 tries failed, last: HTTP 500"]
    assert rejected.outputs == [] and len(dead) >= CLIPS - 1
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").iterdir())  # failures are not cached


def test_missing_endpoint_model_or_key_is_named_before_work(server, monkeypatch):
    monkeypatch.delenv("H2A_TEST_VLM_KEY", raising=False)
    cfg = load_config(None, ["keyframes.verifier=vlm", f"keyframes.vlm.endpoint={server.url!r}",
                             "keyframes.vlm.api_key_env=H2A_TEST_VLM_KEY"])
    with pytest.raises(ConfigError, match="(?s)set keyframes.vlm.model.*H2A_TEST_VLM_KEY .the API key. is not set"):
        check_backends(cfg, STAGES)
    dead = load_config(None, ["keyframes.verifier=vlm", "keyframes.vlm.endpoint='http://127.0.0.1:9/v1'",
                              "keyframes.vlm.model=x"])
    with pytest.raises(ConfigError, match=r"endpoint http://127.0.0.1:9 is unreachable"):
        check_backends(dead, STAGES)


def test_the_sidecar_describes_and_the_vlm_fills_what_it_left_empty():
    from stages.vlm import described

    vlm = {"instruction": "pick up the mug", "action": "pick up", "object_category": "mug"}
    full = SimpleNamespace(instruction="lift the cup", action="lift", object_category="cup")
    assert described(full, vlm) == {**vars(full), "instruction_source": "sidecar"}
    only_object = SimpleNamespace(instruction="", action=None, object_category="cup")
    assert described(only_object, vlm) == {"instruction": "pick up the mug", "action": "pick up",
                                           "object_category": "cup", "instruction_source": "sidecar+vlm"}
    bare = SimpleNamespace(instruction="", action=None, object_category=None)
    assert described(bare, vlm) == {**vlm, "instruction_source": "vlm"}
    assert described(bare, {}) == {"instruction": "", "action": None, "object_category": None, "instruction_source": "none"}


def test_kept_events_carry_the_vlm_description_where_the_sidecar_has_none(chain_no_depth, server, tmp_path, monkeypatch):
    from human2afford.config import VlmConfig

    clips = chain_no_depth.input_of("keyframes")
    bare = mutate(clips[0], instruction="", action=None, object_category=None)
    named = mutate(clips[1], instruction="", action=None, object_category="cup")
    monkeypatch.setenv("H2A_TEST_VLM_KEY", KEY)
    run = lambda: run_stage(KeyframesStage, chain_no_depth.context, [bare, named, clips[2]], backend="pixels",  # noqa: E731
                            verifier="vlm", vlm=VlmConfig(**_vlm(server, tmp_path)))
    result = run()
    by_clip = {o.clip_id: o for o in result.outputs}
    assert (by_clip[bare.clip_id].instruction, by_clip[bare.clip_id].action, by_clip[bare.clip_id].object_category,
            by_clip[bare.clip_id].instruction_source) == ("pick up the mug", "pick up", "mug", "vlm")
    assert (by_clip[named.clip_id].instruction, by_clip[named.clip_id].object_category,
            by_clip[named.clip_id].instruction_source) == ("pick up the mug", "cup", "sidecar+vlm")
    third = by_clip[clips[2].clip_id]  # the synthetic sidecar's own narration stands
    assert (third.instruction, third.object_category, third.instruction_source) == (clips[2].instruction, clips[2].object_category, "sidecar")
    asked = len(server.requests)
    assert [o.instruction for o in run().outputs] == [o.instruction for o in result.outputs]
    assert len(server.requests) == asked  # the description came from the cache


def test_without_a_verifier_the_description_is_the_sidecars(chain_no_depth):
    clips = chain_no_depth.input_of("keyframes")
    bare = mutate(clips[0], instruction="", action=None, object_category=None)
    result = run_stage(KeyframesStage, chain_no_depth.context, [bare, clips[1]], backend="pixels")
    assert sorted(o.instruction_source for o in result.outputs) == ["none", "sidecar"]


def _without_narration(root, to):
    """A copy of the clips whose sidecars keep hands and intrinsics but no instruction, action or object."""
    import shutil

    shutil.copytree(root, to)
    for sidecar in to.glob("*.json"):
        if sidecar.name.endswith(".gt.json"):
            continue
        data = json.loads(sidecar.read_text())
        for k in ("instruction", "action", "object"):
            data.pop(k, None)
        sidecar.write_text(json.dumps(data))
    return to


def test_a_pipeline_run_then_a_second_run_pays_nothing_twice(chain_no_depth, server, tmp_path, monkeypatch):
    from human2afford.pipeline import run_pipeline
    from tests.helpers import dataset_rows

    monkeypatch.setenv("H2A_TEST_VLM_KEY", KEY)
    clips = _without_narration(chain_no_depth.root, tmp_path / "clips")
    sets = ["keyframes.verifier=vlm"] + [f"keyframes.vlm.{k}={json.dumps(v)}" for k, v in _vlm(server, tmp_path).items()]
    first = run_pipeline(load_config(None, sets, executor="serial"), str(clips), str(tmp_path / "a"))
    asked = len(server.requests)
    assert asked >= CLIPS and first["stages"]["keyframes"]["out"] >= CLIPS
    rows = dataset_rows(tmp_path / "a")
    assert rows and {(r["instruction"], r["action"], r["object_category"], r["instruction_source"]) for r in rows} == {
        ("pick up the mug", "pick up", "mug", "vlm")}  # the narration-less clips are described by the VLM
    # a new output directory (or a run resumed after a kill): keyframes runs again, the VLM is not asked
    second = run_pipeline(load_config(None, sets, executor="serial"), str(clips), str(tmp_path / "b"))
    assert len(server.requests) == asked and second["samples"] == first["samples"]
    assert [r["instruction"] for r in dataset_rows(tmp_path / "b")] == [r["instruction"] for r in rows]
    for out in (tmp_path / "a", tmp_path / "b"):
        assert not [p for p in out.rglob("*") if p.is_file() and KEY.encode() in p.read_bytes()]


def test_a_refusal_is_not_retried_but_a_rate_limit_is(chain_no_depth, server, tmp_path, monkeypatch):
    server.default = "400"
    refused = _run(chain_no_depth, server, tmp_path, monkeypatch, on_failure="reject")
    assert refused.outputs == [] and len(server.requests) == len(refused.rejects)  # one request per event
    assert {r.reason for r in refused.rejects} == {"vlm verifier unavailable: refused: HTTP 400"}
    server.default, server.script, server.requests = "ok", ["429", "429"], []
    limited = _run(chain_no_depth, server, tmp_path, monkeypatch, on_failure="reject", cache_dir=str(tmp_path / "c2"))
    assert limited.rejects == [] and len(server.requests) == len(limited.outputs) + 2


def test_the_annotated_path_is_verified_too(chain, server, tmp_path, monkeypatch):
    """verifier = "vlm" with given hands and sensor depth: the VLM's no drops the events there too."""
    server.default = "no"
    result = _run(chain, server, tmp_path, monkeypatch, backend="sidecar")
    assert result.outputs == [] and len(result.rejects) == CLIPS and len(server.requests) == CLIPS
    assert all(r.reason.startswith("vlm: no contact at frame") for r in result.rejects)


def _image_of(frames_text: str, frame: int) -> int:
    """The image number the selection prompt gives ``frame``."""
    import re

    return {int(f): int(i) for i, f in re.findall(r"image (\d+) = frame (\d+)", frames_text)}[frame]


def test_select_moves_the_frames_where_the_vlm_points(chain, server, tmp_path, monkeypatch):
    """task = "select": the model sees the frames around the candidate and picks I_c and I_p; the
    event then has them (frames, images, id), and a pick out of order is a reject that says so."""
    import re

    found = run_stage(KeyframesStage, chain.context, chain_no_depth_inputs(chain), backend="sidecar")

    def pick(body):  # the frame after the candidate's contact (the last shown is 4 after it), the first shown
        text = body["messages"][1]["content"][0]["text"]
        frames = [int(f) for f in re.findall(r"= frame (\d+)", text)]
        assert len(frames) == len(body["messages"][1]["content"]) - 1 and frames == sorted(set(frames))
        contact = frames[-1] - 4
        return {"contact_image": _image_of(text, contact + 1), "pre_contact_image": 1,
                "object_category": "mug", "reason": "the fingers close at this frame"}

    server.default = pick
    result = _run(chain, server, tmp_path, monkeypatch, backend="sidecar", task="select")
    assert result.rejects == [] and len(result.outputs) == CLIPS
    for out, before in zip(result.outputs, found.outputs):
        assert out.contact_frame == before.contact_frame + 1
        assert out.pre_contact_frame < before.contact_frame - 4 and out.pre_contact_frame != before.pre_contact_frame
        assert out.event_id != before.event_id and out.rgb_c != before.rgb_c and out.rgb_p != before.rgb_p
    server.default = lambda body: {"contact_image": 2, "pre_contact_image": 5, "reason": "?"}
    backwards = _run(chain, server, tmp_path, monkeypatch, backend="sidecar", task="select",
                     cache_dir=str(tmp_path / "c3"))
    assert backwards.outputs == [] and {r.reason.split(" (")[0] for r in backwards.rejects} == {
        "vlm: chose images 5 and 2 of " + r.reason.split(" of ")[1].split(" ")[0] for r in backwards.rejects}
    server.default = lambda body: {"contact_image": None, "pre_contact_image": None, "reason": "a wave"}
    none = _run(chain, server, tmp_path, monkeypatch, backend="sidecar", task="select", cache_dir=str(tmp_path / "c4"))
    assert none.outputs == [] and all("vlm: no grasp in the frames around" in r.reason and "(a wave)" in r.reason
                                      for r in none.rejects)
