"""The ``vlm`` keyframes verifier: the paper's false-positive filtering of candidate contact and
pre-contact frames by a vision-language model, through any OpenAI-compatible chat-completions
endpoint with images (``keyframes.vlm``).

The model sees I_p and I_c of a candidate event and answers JSON (:class:`VlmVerdict`, validated by
pydantic): whether I_c shows the hand touching the object and I_p the object still free, plus the
action, object category and instruction it describes. Requests time out, are retried with
exponential backoff (errors, timeouts and malformed answers alike) and are limited in number at
once per process; every valid answer is cached on disk under a key of the clip, the two frames,
the prompt and the model, so a resumed or repeated run pays for nothing twice. The API key is read
from the environment variable ``keyframes.vlm.api_key_env`` at request time and goes nowhere else.
A 4xx answer (a bad request, a wrong key, an unknown model) is not retried: asking again changes
nothing; 408 and 429 (timeout, rate limit) are.

``keyframes.vlm.task = "select"`` is the paper's use of the model: it sees the frames around the
candidate's interaction-state change (every frame within ``select_contact_frames`` of the
candidate contact, and ``select_pre_frames`` spread over the ``max_gap_s`` before them) and picks
the contact frame and the pre-contact frame itself (:class:`VlmSelection`), or says there is no
grasp. The verifier runs on both keyframes backends' events (:class:`VlmVerifier`).
"""
from __future__ import annotations

import base64
import json
import os
import socket
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, TypeVar
from urllib.parse import urlparse

import cv2
import numpy as np
from pydantic import BaseModel, ValidationError

from human2afford.config import KeyframesConfig, VlmConfig, digest
from human2afford.media import encode_rgb
from human2afford.storage import Storage
from schemas import ClipRecord
from stages.base import StageContext
from stages.common import read_rgb_frames

PROMPT_VERSION = "1"
SYSTEM_PROMPT = (
    "You check candidate key frames of a video of a person's hand grasping an object. Image 1 is the "
    "pre-contact frame, image 2 the contact frame. Answer only a JSON object with the keys: "
    '"contact" (true if image 2 shows the hand touching or grasping an object), "pre_contact_free" '
    '(true if in image 1 the same object is visible and not yet touched), "action" (a verb phrase), '
    '"object_category" (a short noun), "instruction" (one imperative sentence a robot could follow), '
    '"reason" (one short sentence).')


DESCRIBED = ("instruction", "action", "object_category")
RETRIED_4XX = (408, 429)  # a timeout and a rate limit pass; other 4xx answers would come again


def described(record: ClipRecord, vlm: dict[str, str]) -> dict[str, str | None]:
    """The sample's instruction, action and object_category, and ``instruction_source``.

    The sidecar's values (a human's narration, or the dataset's) win; the VLM's description
    ``vlm`` fills only what the sidecar left empty. ``instruction_source``: ``sidecar`` (all as the
    sidecar gave), ``vlm`` (the sidecar gave none of them), ``sidecar+vlm`` (the VLM filled some),
    ``none`` (nobody described the clip)."""
    given = {k: getattr(record, k) or None for k in DESCRIBED}
    out = {k: given[k] or vlm.get(k) for k in DESCRIBED}
    from_sidecar = any(given.values())
    from_vlm = any(out[k] and not given[k] for k in DESCRIBED)
    source = {(True, False): "sidecar", (False, True): "vlm", (True, True): "sidecar+vlm"}.get((from_sidecar, from_vlm), "none")
    return {**out, "instruction": out["instruction"] or "", "instruction_source": source}


class VlmVerdict(BaseModel):
    contact: bool
    pre_contact_free: bool
    action: str | None = None
    object_category: str | None = None
    instruction: str | None = None
    reason: str = ""


SELECT_PROMPT = (
    "You pick key frames of a video of a person's hand grasping an object. The images are frames of the "
    "video in time order; the text names each image's frame number. Answer only a JSON object with the keys: "
    '"contact_image" (the number of the first image in which the named hand has closed on the object and '
    'holds it, before the object moves; null if no image shows a grasp), "pre_contact_image" (the number of '
    "the latest image before it in which the same object is fully visible and not yet touched; null if none "
    'is), "action" (a verb phrase), "object_category" (a short noun), "instruction" (one imperative sentence '
    'a robot could follow), "reason" (one short sentence).')


class VlmSelection(BaseModel):
    """The model's choice among the images it was shown, numbered from 1."""

    contact_image: int | None = None
    pre_contact_image: int | None = None
    action: str | None = None
    object_category: str | None = None
    instruction: str | None = None
    reason: str = ""


@dataclass(frozen=True)
class Candidate:
    """A candidate event: the hand's side, its pre-contact and contact frames."""

    side: str
    pre: int
    contact: int

    @classmethod
    def of(cls, event) -> "Candidate":
        """From a keyframes record (``hand_side``, ``pre_contact_frame``, ``contact_frame``) or an
        event with ``side``, ``pre`` and ``contact``."""
        if hasattr(event, "contact_frame"):
            return cls(event.hand_side, int(event.pre_contact_frame), int(event.contact_frame))
        return cls(event.side, int(event.pre), int(event.contact))


class VlmError(Exception):
    """A request that failed: HTTP error, timeout, or an answer that is not a valid verdict."""


class VlmRefused(VlmError):
    """The endpoint refused the request itself (4xx other than 408 and 429): not retried."""


def _data_url(rgb: np.ndarray, max_side: int) -> str:
    h, w = rgb.shape[:2]
    scale = min(1.0, max_side / max(h, w))
    if scale < 1:
        rgb = cv2.resize(rgb, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    return "data:image/png;base64," + base64.b64encode(encode_rgb(rgb)).decode()



A = TypeVar("A", bound=BaseModel)


class VlmClient:
    """Chat completions with images: timeouts, retries with backoff, a concurrency limit, a cache."""

    _slots: dict[int, threading.BoundedSemaphore] = {}

    def __init__(self, config: VlmConfig):
        self.config = config
        self.cache_dir = Path(config.cache_dir).expanduser()
        self.requests = 0  # HTTP requests this client sent (tests and the report read it)
        self.slots = self._slots.setdefault(config.max_concurrency, threading.BoundedSemaphore(config.max_concurrency))

    def requirements(self) -> list[str]:
        cfg, problems = self.config, []
        if not cfg.endpoint:
            return ["set keyframes.vlm.endpoint (an OpenAI-compatible chat-completions base URL)"]
        if not cfg.model:
            problems.append("set keyframes.vlm.model")
        if cfg.api_key_env and not os.environ.get(cfg.api_key_env):
            problems.append(f"environment variable {cfg.api_key_env} (the API key) is not set")
        url = urlparse(cfg.endpoint)
        port = url.port or (443 if url.scheme == "https" else 80)
        try:
            socket.create_connection((url.hostname or "", port), timeout=min(cfg.timeout_s, 5)).close()
        except OSError as e:
            problems.append(f"endpoint {url.scheme}://{url.hostname}:{port} is unreachable ({type(e).__name__})")
        return problems

    def cache_key(self, clip_id: str, frames: tuple[int, int], prompt: str) -> str:
        return digest({"clip": clip_id, "frames": list(frames), "prompt": prompt, "model": self.config.model,
                       "version": PROMPT_VERSION}, 32)

    def verdict(self, key: str, messages: Callable[[], list[dict]], answer: type[A] = VlmVerdict) -> A:
        """The cached answer, else ask (with retries; ``messages`` built only then); raises
        :class:`VlmError` when every try failed. ``answer``: the pydantic model of the answer."""
        path = self.cache_dir / f"{key}.json"
        cached = self.cached(key, answer)
        if cached is not None:
            return cached
        verdict = self._ask_with_retries(messages(), answer)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(verdict.model_dump_json())
        tmp.replace(path)  # atomic: a killed run leaves no half-written answer
        return verdict

    def cached(self, key: str, answer: type[A] = VlmVerdict) -> A | None:
        """The answer cached under ``key``, if there is a valid one (a damaged entry is asked again)."""
        path = self.cache_dir / f"{key}.json"
        try:
            return answer.model_validate_json(path.read_text()) if path.exists() else None
        except (ValidationError, OSError):
            return None

    def _ask_with_retries(self, messages: list[dict], answer: type[A]) -> A:
        wait, last = self.config.backoff_s, "no try"
        for attempt in range(self.config.retries + 1):
            if attempt:
                time.sleep(wait)
                wait *= 2
            try:
                return self._ask(messages, answer)
            except VlmRefused as e:
                raise VlmError(f"refused: {e}") from None
            except VlmError as e:
                last = str(e)
        raise VlmError(f"{self.config.retries + 1} tries failed, last: {last}")

    def _ask(self, messages: list[dict], answer: type[A]) -> A:
        cfg = self.config
        body = json.dumps({"model": cfg.model, "messages": messages, "temperature": 0,
                           "response_format": {"type": "json_object"}}).encode()
        headers = {"Content-Type": "application/json"}
        if cfg.api_key_env and os.environ.get(cfg.api_key_env):
            headers["Authorization"] = "Bearer " + os.environ[cfg.api_key_env]
        request = urllib.request.Request(cfg.endpoint.rstrip("/") + "/chat/completions", body, headers, method="POST")
        with self.slots:
            self.requests += 1
            try:
                with urllib.request.urlopen(request, timeout=cfg.timeout_s) as response:
                    payload = response.read()
            except urllib.error.HTTPError as e:
                if 400 <= e.code < 500 and e.code not in RETRIED_4XX:
                    raise VlmRefused(f"HTTP {e.code}") from None
                raise VlmError(f"HTTP {e.code}") from None
            except (urllib.error.URLError, TimeoutError, socket.timeout, ConnectionError) as e:
                raise VlmError(f"{type(e).__name__}: {getattr(e, 'reason', e)}"[:200]) from None
        return parse_answer(payload, answer)


def parse_answer(payload: bytes, answer: type[A] = VlmVerdict) -> A:
    """A chat-completions response body -> its validated answer (code fences tolerated)."""
    try:
        content = json.loads(payload)["choices"][0]["message"]["content"]
        text = content.strip().removeprefix("```json").removeprefix("```").removesuffix("```")
        return answer.model_validate_json(text)
    except (ValueError, KeyError, IndexError, TypeError) as e:
        raise VlmError(f"malformed answer ({type(e).__name__})") from None


class VlmVerifier:
    """The VLM's word on a candidate event (``task = "verify"``: keep or drop it; ``"select"``:
    the contact and pre-contact frames it picks among the frames around it) and the clip
    description it gave with it."""

    needs = ("an OpenAI-compatible chat-completions endpoint with images (Gemini's, or vLLM / SGLang / Ollama "
             "serving e.g. Qwen2.5-VL) in keyframes.vlm.endpoint and .model; the API key's variable in .api_key_env")

    def __init__(self, config: KeyframesConfig):
        self.config = config
        self.client = VlmClient(config.vlm)
        self.context = StageContext(Storage(), "")

    @staticmethod
    def requirements(config: KeyframesConfig) -> list[str]:
        return VlmClient(config.vlm).requirements()

    @property
    def selects(self) -> bool:
        return self.config.vlm.task == "select"

    # --- what the stage asks ---------------------------------------------------------------
    def review(self, record: ClipRecord, event) -> tuple[Candidate | None, str | None]:
        """(the event as the VLM leaves it, None) or (None, why it is dropped). ``event``: a
        keyframes record or an event (:meth:`Candidate.of`). When every try failed the event
        stands (``on_failure = "keep"``) or is dropped."""
        candidate = Candidate.of(event)
        try:
            return (self._select(record, candidate) if self.selects else self._verify(record, candidate))
        except VlmError as e:
            if self.config.vlm.on_failure == "keep":
                return candidate, None  # the pixel evidence stands, as with no verifier
            return None, f"vlm verifier unavailable: {e}"

    def description(self, record: ClipRecord, event) -> dict[str, str]:
        """The clip description the VLM gave with its answer on ``event`` (action,
        object_category, instruction; only those it named), from the cache that :meth:`review`
        filled: never a request. For a selection, ``event`` is the candidate it was asked about."""
        answer = self.client.cached(self._key(record, Candidate.of(event))[0], self._answer)
        if answer is None:
            return {}
        return {k: v.strip() for k, v in answer.model_dump(include=set(DESCRIBED)).items() if v and v.strip()}

    # --- verify -------------------------------------------------------------------------
    def _verify(self, record: ClipRecord, c: Candidate) -> tuple[Candidate | None, str | None]:
        verdict = self._answer_for(record, c)
        if not verdict.contact:
            return None, f"vlm: no contact at frame {c.contact} ({verdict.reason})"[:300]
        if not verdict.pre_contact_free:
            return None, f"vlm: pre-contact frame {c.pre} is not free ({verdict.reason})"[:300]
        return c, None

    # --- select -------------------------------------------------------------------------
    def shown_frames(self, record: ClipRecord, c: Candidate) -> list[int]:
        """The frames the model is shown for a selection, in time order: every frame within
        ``select_contact_frames`` of the candidate contact, ``select_pre_frames`` spread over the
        ``max_gap_s`` before them, and the candidate's own pre-contact frame."""
        cfg = self.config.vlm
        near = range(max(0, c.contact - cfg.select_contact_frames),
                     min(record.num_frames, c.contact + cfg.select_contact_frames + 1))
        first = max(0, near.start - int(round(self.config.max_gap_s * record.fps)))
        before = np.linspace(first, max(first, near.start - 1), cfg.select_pre_frames).round().astype(int)
        return sorted({*near, *(int(f) for f in before if f < near.start), c.pre})

    def _select(self, record: ClipRecord, c: Candidate) -> tuple[Candidate | None, str | None]:
        shown = self.shown_frames(record, c)
        pick = self._answer_for(record, c)
        if pick.contact_image is None:
            return None, f"vlm: no grasp in the frames around frame {c.contact} ({pick.reason})"[:300]
        if pick.pre_contact_image is None:
            return None, f"vlm: no free pre-contact frame before frame {c.contact} ({pick.reason})"[:300]
        n = len(shown)
        if not (1 <= pick.pre_contact_image < pick.contact_image <= n):
            return None, (f"vlm: chose images {pick.pre_contact_image} and {pick.contact_image} of {n} "
                          "(the pre-contact image must come first)")
        return Candidate(c.side, shown[pick.pre_contact_image - 1], shown[pick.contact_image - 1]), None

    # --- requests -------------------------------------------------------------------------
    @property
    def _answer(self) -> type[BaseModel]:
        return VlmSelection if self.selects else VlmVerdict

    def _frames(self, record: ClipRecord, c: Candidate) -> list[int]:
        return self.shown_frames(record, c) if self.selects else [c.pre, c.contact]

    def _prompt(self) -> str:
        return SELECT_PROMPT if self.selects else SYSTEM_PROMPT

    def _key(self, record: ClipRecord, c: Candidate) -> tuple[str, list[int]]:
        frames = self._frames(record, c)
        prompt = self._prompt() + "\n" + self._text(record, c, frames)
        return self.client.cache_key(record.clip_id, tuple(frames), prompt), frames

    def _answer_for(self, record: ClipRecord, c: Candidate):
        key, frames = self._key(record, c)
        return self.client.verdict(key, lambda: self._messages(record, c, frames), self._answer)

    def _text(self, record: ClipRecord, c: Candidate, frames: list[int]) -> str:
        hint = f" The sidecar calls the object {record.object_category!r}." if record.object_category else ""
        if not self.selects:
            return f"The {c.side} hand.{hint}"
        numbers = ", ".join(f"image {i} = frame {f}" for i, f in enumerate(frames, 1))
        return f"The {c.side} hand.{hint} {numbers}."

    def _messages(self, record: ClipRecord, c: Candidate, frames: list[int]) -> list[dict]:
        rgb = read_rgb_frames(self.context, record, frames)
        images = [{"type": "image_url", "image_url": {"url": _data_url(rgb[f], self.config.vlm.max_image_side)}}
                  for f in frames]
        return [{"role": "system", "content": self._prompt()},
                {"role": "user", "content": [{"type": "text", "text": self._text(record, c, frames)}, *images]}]
