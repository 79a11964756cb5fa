"""A grounded mask as a ``mask`` backend (a model backend: served by an actor pool, batched).

``grounded-sam2``: GroundingDINO (transformers, ``mask.grounding_dino_dir``) finds boxes of the
clip's object category in I_p; the boxes are filtered by the hand prior (a box must come within
``box_reach_palms`` palm lengths of the fingertips at I_c, projected into I_p as the other mask
backends do: the camera is static between I_p and I_c, and must not be the hand itself); the best
remaining box and a positive point at the fingertips' centre prompt SAM2 (transformers'
``Sam2Model``, ``mask.sam2_dir``), whose mask, minus the hand seen in I_p, is the object's.

``mask.segment_frame = "contact"`` is the paper's order: the detector and SAM2 run on I_c, where
the hand's box says which object it holds (a box must overlap the fingertips' reach there and not
be the hand itself); the mask is then carried to I_p by the points inside it, tracked from I_c to
I_p with pyramidal Lucas-Kanade (forward-backward checked, a similarity fitted with RANSAC), and
SAM2 runs once more on I_p, prompted with the carried mask's box and its innermost point, to take
in the part the hand hid at I_c (the carried mask itself when SAM2 strays from it).

Inputs are prepared here (OpenCV resize and ImageNet normalisation; boxes and points rescaled),
because transformers' ``Sam2ImageProcessor`` needs torchvision. One actor holds both models:
a batch runs the detector over all its frames, filters, then SAM2 over all of them.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from human2afford.config import MaskConfig
from human2afford.geometry import TIPS, hand_mask
from human2afford.media import decode_rgb, encode_mask
from schemas import DepthRecord, MaskRecord
from stages.base import Reject
from stages.common import FINGER_RADIUS_M, Hand, hands_by_frame, palm_px
from stages.depth_models import IMAGENET_MEAN, IMAGENET_STD, weights_missing
from stages.models import ModelBackend, missing_packages

MEAN, STD = np.asarray(IMAGENET_MEAN, np.float32), np.asarray(IMAGENET_STD, np.float32)


@dataclass
class GroundingItem:
    """One frame to segment: the frame (H, W, 3) uint8, the text prompt, and the hand prior in its
    pixels: the fingertips' centre (2,), the reach (pixels) and the hand's box (4,) or None.
    Segmenting I_c (``to_rgb`` set): ``to_rgb`` is I_p, where the mask is carried, and ``hand``
    (H, W) bool the hand's pixels in I_c (never the object's)."""

    rgb: np.ndarray
    prompt: str
    tips_uv: np.ndarray
    reach_px: float
    hand_box: np.ndarray | None
    to_rgb: np.ndarray | None = None
    hand: np.ndarray | None = None


@dataclass
class GroundingResult:
    """SAM2's mask logits (h, w) float32 at its own resolution, the chosen box (x0, y0, x1, y1)
    in I_p's pixels and its detector score; or ``why`` no box passed the prior."""

    logits: np.ndarray | None = None
    box: np.ndarray | None = None
    score: float = 0.0
    why: str | None = None
    carried: np.ndarray | None = None  # segmenting I_c: the mask carried to I_p, (H, W) bool


def detector_prompt(category: str | None) -> str:
    """GroundingDINO's prompt convention: lower case, phrases ending in ' .'."""
    return f"{(category or 'object').strip().lower()} ."


def box_distance(boxes: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(N, 4) boxes x0 y0 x1 y1, (2,) point -> (N,) pixels from the point to each box (0 inside)."""
    dx = np.maximum(np.maximum(boxes[:, 0] - point[0], point[0] - boxes[:, 2]), 0)
    dy = np.maximum(np.maximum(boxes[:, 1] - point[1], point[1] - boxes[:, 3]), 0)
    return np.hypot(dx, dy)


def box_iou(boxes: np.ndarray, box: np.ndarray) -> np.ndarray:
    x0, y0 = np.maximum(boxes[:, 0], box[0]), np.maximum(boxes[:, 1], box[1])
    x1, y1 = np.minimum(boxes[:, 2], box[2]), np.minimum(boxes[:, 3], box[3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])  # noqa: E731
    return inter / np.maximum(area(boxes) + area(box) - inter, 1e-9)


def pick_box(boxes: np.ndarray, scores: np.ndarray, item: GroundingItem, threshold: float,
             hand_iou: float) -> tuple[int | None, str]:
    """Index of the best-scoring box that passes the threshold and the hand prior (None, why)."""
    ok = scores >= threshold
    counted = int(ok.sum())
    ok &= box_distance(boxes, item.tips_uv) <= item.reach_px
    if item.hand_box is not None:
        ok &= box_iou(boxes, item.hand_box) <= hand_iou
    if not ok.any():
        return None, (f"no {item.prompt[:-2]!r} box near the hand's contact region "
                      f"({counted} of {len(boxes)} boxes above the score threshold)")
    return int(np.flatnonzero(ok)[np.argmax(scores[ok])]), ""


GROWTH_MAX = 12.0  # SAM2's mask on I_p may be this many times the carried one (what the hand hid), no more


def takes_in(refined: np.ndarray, carried: np.ndarray, cover: float) -> bool:
    """``refined`` (H, W) bool holds at least ``cover`` of ``carried`` and is at most
    :data:`GROWTH_MAX` times its size: the same object, with the part the hand hid at I_c."""
    size = carried.sum()
    return bool(size and (refined & carried).sum() >= cover * size and refined.sum() <= GROWTH_MAX * size)


def carry_mask(rgb_from: np.ndarray, rgb_to: np.ndarray, mask: np.ndarray, points: int = 200) -> np.ndarray | None:
    """(H, W) bool ``mask`` of ``rgb_from`` -> where it lies in ``rgb_to`` (H, W, 3 uint8 each):
    corners inside it tracked with pyramidal Lucas-Kanade, kept where the track back lands
    within a pixel of its start, a similarity fitted with RANSAC (the identity for fewer than 6
    tracks: a plain object shows few corners and, before contact, does not move; and where the fit
    matches the pixels worse than the identity). None for an empty mask."""
    if not mask.any():
        return None
    gray_a, gray_b = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (rgb_from, rgb_to))
    corners = cv2.goodFeaturesToTrack(gray_a, points, 0.01, 3, mask=mask.astype(np.uint8))
    warp = np.eye(2, 3, dtype=np.float64)
    if corners is not None and len(corners) >= 6:
        lk = dict(winSize=(21, 21), maxLevel=3)
        ahead, ok, _ = cv2.calcOpticalFlowPyrLK(gray_a, gray_b, corners, None, **lk)
        back, ok_back, _ = cv2.calcOpticalFlowPyrLK(gray_b, gray_a, ahead, None, **lk)
        good = (ok.ravel() == 1) & (ok_back.ravel() == 1) & (np.linalg.norm((back - corners)[:, 0], axis=1) < 1.0)
        if good.sum() >= 6:
            fitted, _ = cv2.estimateAffinePartial2D(corners[good], ahead[good], method=cv2.RANSAC,
                                                    ransacReprojThreshold=2.0)
            # the fit wins only where it matches the pixels better than staying put: a moving arm
            # beside a resting object drags corners along
            if fitted is not None and _misfit(gray_a, gray_b, mask, fitted) < _misfit(gray_a, gray_b, mask, warp):
                warp = fitted
    h, w = mask.shape
    return cv2.warpAffine(mask.astype(np.uint8), warp, (w, h), flags=cv2.INTER_NEAREST).astype(bool)


def _misfit(gray_a: np.ndarray, gray_b: np.ndarray, mask: np.ndarray, warp: np.ndarray) -> float:
    """Median grey difference (0-255) between the masked pixels of ``gray_a`` and where ``warp``
    puts them in ``gray_b``."""
    h, w = mask.shape
    moved = cv2.warpAffine(gray_a, warp, (w, h), flags=cv2.INTER_LINEAR)
    where = cv2.warpAffine(mask.astype(np.uint8), warp, (w, h), flags=cv2.INTER_NEAREST).astype(bool)
    if not where.any():
        return float("inf")
    return float(np.median(np.abs(moved[where].astype(np.float32) - gray_b[where])))


def sam_input_size(config) -> int:
    """The square side SAM2 takes its image at: its prompt encoder's (transformers' Sam2Config), or
    the config's own ``image_size``."""
    prompt = getattr(config, "prompt_encoder_config", None)
    return int(getattr(prompt, "image_size", None) or config.image_size)


def hand_box(hand: Hand) -> np.ndarray:
    uv = hand.joints_uv
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


class GroundedSam2Mask(ModelBackend):
    config: MaskConfig
    needs = ("transformers directories of GroundingDINO (e.g. IDEA-Research/grounding-dino-tiny) in "
             "mask.grounding_dino_dir and SAM2 (e.g. facebook/sam2.1-hiera-tiny) in mask.sam2_dir")

    def requirements(self) -> list[str]:
        return (missing_packages("transformers")
                + weights_missing(self.config.grounding_dino_dir, "mask.grounding_dino_dir", "GroundingDINO weights")
                + weights_missing(self.config.sam2_dir, "mask.sam2_dir", "SAM2 weights"))

    @property
    def source(self) -> str:
        names = (Path(d).expanduser().name for d in (self.config.grounding_dino_dir, self.config.sam2_dir))
        return f"{self.name}:{'+'.join(names)}"

    def load(self, device: str) -> None:
        import torch
        from transformers import AutoModelForMaskGeneration, AutoModelForZeroShotObjectDetection, AutoTokenizer
        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()  # the run has its own progress; a bar per actor would garble it

        self.torch, self.device = torch, device
        remote = self.config.trust_remote_code
        self.detector = AutoModelForZeroShotObjectDetection.from_pretrained(
            self.config.grounding_dino_dir, trust_remote_code=remote).to(device).eval()
        self.tokenizer = AutoTokenizer.from_pretrained(self.config.grounding_dino_dir, trust_remote_code=remote)
        self.sam = AutoModelForMaskGeneration.from_pretrained(self.config.sam2_dir, trust_remote_code=remote).to(device).eval()
        self.sam_size = sam_input_size(self.sam.config)

    # --- per record -----------------------------------------------------------------------
    def prepare(self, record: DepthRecord) -> list[GroundingItem]:
        hands = hands_by_frame(record, record.hand_side)
        at_c = hands.get(record.contact_frame)
        if at_c is None:
            raise Reject(f"grounded-sam2: no {record.hand_side} hand at the contact frame {record.contact_frame} "
                         "(the box prior needs the fingertips)")
        tips = at_c.joints_uv[list(TIPS.values())].mean(axis=0)
        reach = self.config.box_reach_palms * palm_px(at_c)
        prompt = detector_prompt(record.object_category)
        if self.config.segment_frame == "contact":
            rgb_c = decode_rgb(record.rgb_c)
            hand = (hand_mask(at_c.joints_uv, at_c.joints_cam, rgb_c.shape[:2], float(record.fx), FINGER_RADIUS_M, 2)
                    if record.fx is not None else np.zeros(rgb_c.shape[:2], bool))
            return [GroundingItem(rgb_c, prompt, tips, reach, hand_box(at_c), decode_rgb(record.rgb_p), hand)]
        at_p = hands.get(record.pre_contact_frame)
        return [GroundingItem(decode_rgb(record.rgb_p), prompt, tips, reach, hand_box(at_p) if at_p is not None else None)]

    def finish(self, record: DepthRecord, outputs: list[GroundingResult]) -> list[MaskRecord]:
        (out,) = outputs
        if out.why:
            raise Reject(f"grounded-sam2: {out.why}")
        mask = (out.carried if out.carried is not None else
                cv2.resize(out.logits, (record.width, record.height), interpolation=cv2.INTER_LINEAR) > 0)
        at_p = hands_by_frame(record, record.hand_side).get(record.pre_contact_frame)
        if at_p is not None and record.fx is not None:  # the hand seen in I_p is never the object
            mask &= ~hand_mask(at_p.joints_uv, at_p.joints_cam, mask.shape, float(record.fx), FINGER_RADIUS_M, 2)
        if not mask.any():
            raise Reject("grounded-sam2: SAM2's mask in the chosen box is empty")
        return [MaskRecord.extend(record, mask_p=encode_mask(mask), mask_source=self.source)]

    # --- the models (in the pool actor) ----------------------------------------------------
    def batch_infer(self, items: list[GroundingItem]) -> list[GroundingResult]:
        results: list[Any] = [None] * len(items)
        chosen: list[tuple[int, np.ndarray]] = []
        with self.torch.inference_mode():
            for indices in self._by_shape(items).values():
                for i, (boxes, scores) in zip(indices, self._detect([items[i] for i in indices])):
                    k, why = pick_box(boxes, scores, items[i], self.config.box_threshold, self.config.hand_box_iou)
                    results[i] = GroundingResult(why=why) if k is None else GroundingResult(box=boxes[k], score=float(scores[k]))
                    if k is not None:
                        chosen.append((i, boxes[k]))
            if chosen:
                logits = self._segment([items[i] for i, _ in chosen], [b for _, b in chosen])
                for (i, _), lg in zip(chosen, logits):
                    results[i].logits = lg
                carry = [i for i, _ in chosen if items[i].to_rgb is not None]
                if carry:
                    self._carry([items[i] for i in carry], [results[i] for i in carry])
        return results

    def _carry(self, items: list[GroundingItem], results: list[GroundingResult]) -> None:
        """Masks of I_c -> I_p (``carried``): tracked there (:func:`carry_mask`), then SAM2 on I_p
        prompted with the carried mask's box and innermost point; SAM2's mask where it takes in
        the carried one (:func:`takes_in`), else the carried mask."""
        carried, prompts = [], []
        for item, res in zip(items, results):
            h, w = item.rgb.shape[:2]
            sam_c = cv2.resize(res.logits, (w, h), interpolation=cv2.INTER_LINEAR) > 0
            # the drawn hand is wider than the hand: a small part it swallows whole keeps SAM2's pixels
            mask_c = sam_c & ~item.hand if (sam_c & ~item.hand).any() else sam_c
            moved = carry_mask(item.rgb, item.to_rgb, mask_c)
            carried.append(moved)
            if moved is None or not moved.any():
                res.why = "SAM2's mask on the contact frame could not be carried to the pre-contact frame"
                continue
            ys, xs = np.nonzero(moved)
            inner = cv2.distanceTransform(moved.astype(np.uint8), cv2.DIST_L2, 5)
            y, x = np.unravel_index(int(np.argmax(inner)), inner.shape)
            prompts.append((len(carried) - 1, GroundingItem(item.to_rgb, item.prompt, np.array([x, y], float), 0.0, None),
                            np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)))
        if prompts:
            logits = self._segment([it for _, it, _ in prompts], [b for _, _, b in prompts])
            for (k, it, _), lg in zip(prompts, logits):
                h, w = it.rgb.shape[:2]
                refined = cv2.resize(lg, (w, h), interpolation=cv2.INTER_LINEAR) > 0
                results[k].carried = refined if takes_in(refined, carried[k], self.config.carry_cover) else carried[k]

    @staticmethod
    def _by_shape(items: list[GroundingItem]) -> dict[tuple, list[int]]:
        groups: dict[tuple, list[int]] = {}
        for i, item in enumerate(items):
            groups.setdefault(item.rgb.shape, []).append(i)
        return groups

    def _detect(self, items: list[GroundingItem]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Frames of one size -> per frame (Q, 4) boxes in its pixels and (Q,) scores (the best
        sigmoid over the prompt's tokens)."""
        torch = self.torch
        h, w = items[0].rgb.shape[:2]
        scale = min(self.config.detector_short_side / min(h, w), self.config.detector_max_side / max(h, w))
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        pixels = np.stack([((cv2.resize(it.rgb, size, interpolation=cv2.INTER_LINEAR) / 255.0 - MEAN) / STD)
                           .transpose(2, 0, 1) for it in items]).astype(np.float32)
        text = self.tokenizer([it.prompt for it in items], padding="longest", return_tensors="pt").to(self.device)
        out = self.detector(pixel_values=torch.from_numpy(pixels).to(self.device),
                            pixel_mask=torch.ones(len(items), size[1], size[0], dtype=torch.long, device=self.device),
                            **text)
        valid = text["attention_mask"].bool()[:, None, :]
        scores = out.logits[..., :valid.shape[-1]].sigmoid().masked_fill(~valid, 0).amax(-1).float().cpu().numpy()
        cx, cy, bw, bh = out.pred_boxes.float().cpu().numpy().transpose(2, 0, 1)
        boxes = np.stack([(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h], -1)
        return list(zip(boxes, scores))

    def _segment(self, items: list[GroundingItem], boxes: list[np.ndarray]) -> list[np.ndarray]:
        """SAM2 with a box and a positive point per frame -> (s/4, s/4) mask logits per frame.
        SAM2 sees the frame resized to s x s (its processor does the same, aspect not kept)."""
        torch, s = self.torch, self.sam_size
        pixels, box_in, points = [], [], []
        for item, box in zip(items, boxes):
            h, w = item.rgb.shape[:2]
            sx, sy = s / w, s / h
            pixels.append(((cv2.resize(item.rgb, (s, s), interpolation=cv2.INTER_LINEAR) / 255.0 - MEAN) / STD)
                          .transpose(2, 0, 1))
            box_in.append([[box[0] * sx, box[1] * sy, box[2] * sx, box[3] * sy]])
            points.append([[[item.tips_uv[0] * sx, item.tips_uv[1] * sy]]])
        tensor = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a), dtype=dt, device=self.device)  # noqa: E731
        out = self.sam(pixel_values=tensor(np.stack(pixels)), input_boxes=tensor(box_in), input_points=tensor(points),
                       input_labels=tensor([[[1]]] * len(items), torch.long), multimask_output=False)
        return list(out.pred_masks[:, 0, 0].float().cpu().numpy())
