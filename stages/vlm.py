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
from pathlib import Path
from typing import Callable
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


class VlmError(Exception):
    """A request that failed: HTTP error, timeout, or an answer that is not a valid verdict."""


def _data_url(rgb: np.ndarray, max_side: int) -> str:
    h, w = rgb.shape[:2]
    scale = min(1.0, max_side / max(h, w))
    if scale < 1:
        rgb = cv2.resize(rgb, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    return "data:image/png;base64," + base64.b64encode(encode_rgb(rgb)).decode()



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

    def verdict(self, key: str, messages: Callable[[], list[dict]]) -> VlmVerdict:
        """The cached verdict, else ask (with retries; ``messages`` built only then); raises
        :class:`VlmError` when every try failed."""
        path = self.cache_dir / f"{key}.json"
        cached = self.cached(key)
        if cached is not None:
            return cached
        verdict = self._ask_with_retries(messages())
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(verdict.model_dump_json())
        tmp.replace(path)  # atomic: a killed run leaves no half-written answer
        return verdict

    def cached(self, key: str) -> VlmVerdict | None:
        """The verdict cached under ``key``, if there is a valid one (a damaged entry is asked again)."""
        path = self.cache_dir / f"{key}.json"
        try:
            return VlmVerdict.model_validate_json(path.read_text()) if path.exists() else None
        except (ValidationError, OSError):
            return None

    def _ask_with_retries(self, messages: list[dict]) -> VlmVerdict:
        wait, last = self.config.backoff_s, "no try"
        for attempt in range(self.config.retries + 1):
            if attempt:
                time.sleep(wait)
                wait *= 2
            try:
                return self._ask(messages)
            except VlmError as e:
                last = str(e)
        raise VlmError(f"{self.config.retries + 1} tries failed, last: {last}")

    def _ask(self, messages: list[dict]) -> VlmVerdict:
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
                raise VlmError(f"HTTP {e.code}") from None
            except (urllib.error.URLError, TimeoutError, socket.timeout, ConnectionError) as e:
                raise VlmError(f"{type(e).__name__}: {getattr(e, 'reason', e)}"[:200]) from None
        return parse_answer(payload)


def parse_answer(payload: bytes) -> VlmVerdict:
    """A chat-completions response body -> its validated verdict (code fences tolerated)."""
    try:
        content = json.loads(payload)["choices"][0]["message"]["content"]
        text = content.strip().removeprefix("```json").removeprefix("```").removesuffix("```")
        return VlmVerdict.model_validate_json(text)
    except (ValueError, KeyError, IndexError, TypeError) as e:
        raise VlmError(f"malformed answer ({type(e).__name__})") from None


class VlmVerifier:
    """keep(record, event): the VLM's verdict on the event's I_p and I_c (None: keep)."""

    needs = ("an OpenAI-compatible chat-completions endpoint with images (Gemini's, or vLLM / SGLang / Ollama "
             "serving e.g. Qwen2.5-VL) in keyframes.vlm.endpoint and .model; the API key's variable in .api_key_env")

    def __init__(self, config: KeyframesConfig):
        self.config = config
        self.client = VlmClient(config.vlm)
        self.context = StageContext(Storage(), "")

    @staticmethod
    def requirements(config: KeyframesConfig) -> list[str]:
        return VlmClient(config.vlm).requirements()

    def _key(self, record: ClipRecord, event) -> tuple[str, tuple[int, int]]:
        frames = (int(event.pre), int(event.contact))
        prompt = SYSTEM_PROMPT + "\n" + self._text(record, event)
        return self.client.cache_key(record.clip_id, frames, prompt), frames

    def _verdict(self, record: ClipRecord, event) -> VlmVerdict:
        key, frames = self._key(record, event)
        return self.client.verdict(key, lambda: self._messages(record, event, frames))

    def description(self, record: ClipRecord, event) -> dict[str, str]:
        """The clip description the VLM gave with its verdict (action, object_category,
        instruction; only those it named), from the cache that keep() filled: never a request
        (an event whose verdict failed has no description)."""
        verdict = self.client.cached(self._key(record, event)[0])
        if verdict is None:
            return {}
        return {k: v.strip() for k, v in verdict.model_dump(include=set(DESCRIBED)).items() if v and v.strip()}

    def keep(self, record: ClipRecord, event) -> str | None:
        try:
            verdict = self._verdict(record, event)
        except VlmError as e:
            if self.config.vlm.on_failure == "keep":
                return None  # the pixel evidence stands, as with no verifier
            return f"vlm verifier unavailable: {e}"
        if not verdict.contact:
            return f"vlm: no contact at frame {event.contact} ({verdict.reason})"[:300]
        if not verdict.pre_contact_free:
            return f"vlm: pre-contact frame {event.pre} is not free ({verdict.reason})"[:300]
        return None

    @staticmethod
    def _text(record: ClipRecord, event) -> str:
        hint = f" The sidecar calls the object {record.object_category!r}." if record.object_category else ""
        return f"The {event.side} hand.{hint}"

    def _messages(self, record: ClipRecord, event, frames: tuple[int, int]) -> list[dict]:
        rgb = read_rgb_frames(self.context, record, list(frames))
        images = [{"type": "image_url", "image_url": {"url": _data_url(rgb[f], self.config.vlm.max_image_side)}}
                  for f in frames]
        return [{"role": "system", "content": SYSTEM_PROMPT},
                {"role": "user", "content": [{"type": "text", "text": self._text(record, event)}, *images]}]
