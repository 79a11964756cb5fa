"""The VLM's oracle stand-in: an OpenAI-compatible chat-completions server (127.0.0.1) that looks
at the images it is sent, finds their frames (:class:`TruthIndex`) and answers from the truth.

- Selection (the prompt names "image i = frame f"): the contact image is the shown frame nearest
  the true contact frame (none when the true contact lies outside what is shown); the pre-contact
  image is the latest shown frame before it in which nothing covers the target where the fingers
  will close (``ClipTruth.hand_free``).
- Verification (two images): contact when image 2 lies within 2 frames of the true contact;
  pre-contact free when nothing covers the target's contact region in image 1.
- The description: the sidecar's instruction and action, the truth's object.

``errors.vlm_wrong``: that fraction of the answers (chosen by a hash of the request) puts the
contact ``vlm_wrong_frames`` frames away from the truth, or says "no contact" when verifying.
"""
from __future__ import annotations

import base64
import json
import re
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import cv2
import numpy as np

from human2afford.oracles.errors import OracleErrors, rng_for
from human2afford.oracles.truth import ClipTruth, TruthIndex

CONTACT_TOLERANCE = 2  # frames: a verified contact this close to the true one is right


def _image(url: str) -> np.ndarray:
    data = base64.b64decode(url.split(",", 1)[1])
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class OracleVlm:
    """Answers one chat-completions request body (a dict) with the content string."""

    def __init__(self, truth_dir: str | Path, errors: OracleErrors):
        self.index = TruthIndex.of(truth_dir)
        self.errors = errors
        self.requests = 0

    def answer(self, body: dict) -> str:
        self.requests += 1
        content = body["messages"][-1]["content"]
        text = next(c["text"] for c in content if c["type"] == "text")
        images = [_image(c["image_url"]["url"]) for c in content if c["type"] == "image_url"]
        clip, first = self.index.find(images[0])
        wrong = rng_for(self.errors, "vlm", text, len(images)).random() < self.errors.vlm_wrong
        frames = [int(f) for f in re.findall(r"image \d+ = frame (\d+)", text)]
        described = {"action": clip.sidecar.get("action"), "object_category": clip.gt.get("object"),
                     "instruction": clip.sidecar.get("instruction")}
        if frames:
            return json.dumps({**self._select(clip, frames, wrong), **described})
        found = [self.index.find(img)[1] for img in images]
        return json.dumps({**self._verify(clip, found, wrong), **described})

    def _select(self, clip: ClipTruth, frames: list[int], wrong: bool) -> dict:
        truth = int(clip.gt["contact_frame"]) + (self.errors.vlm_wrong_frames if wrong else 0)
        if not frames[0] <= truth <= frames[-1]:
            return {"contact_image": None, "pre_contact_image": None, "reason": "no grasp among these frames"}
        contact = int(np.argmin([abs(f - truth) for f in frames]))
        free = [i for i in range(contact) if clip.hand_free(frames[i])]
        return {"contact_image": contact + 1, "pre_contact_image": free[-1] + 1 if free else None,
                "reason": "the fingers close on the object" if free else "the object is covered in every frame before"}

    def _verify(self, clip: ClipTruth, found: list[int], wrong: bool) -> dict:
        pre, contact = found[0], found[-1]
        touching = abs(contact - int(clip.gt["contact_frame"])) <= CONTACT_TOLERANCE and not wrong
        return {"contact": touching, "pre_contact_free": clip.hand_free(pre),
                "reason": "the hand grasps the object" if touching else "no grasp in image 2"}


class OracleVlmServer:
    """:class:`OracleVlm` behind ``POST {url}/chat/completions``; ``close()`` stops it."""

    def __init__(self, truth_dir: str | Path, errors: OracleErrors):
        self.vlm = OracleVlm(truth_dir, errors)
        vlm = self.vlm
        lock = threading.Lock()

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                with lock:
                    content = vlm.answer(body)
                data = json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}]}).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
