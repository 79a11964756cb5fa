"""grounded-sam2: a real GroundingDINO and a real Sam2Model (tiny configs, random weights) from
local directories, in-process and through the actor pool; the hand prior on the boxes."""
import numpy as np
import pytest

from human2afford.config import ConfigError, load_config
from human2afford.dag import STAGES, stage_keys
from human2afford.media import decode_mask
from stages.mask import MaskStage
from stages.mask.models import GroundingItem, box_distance, detector_prompt, pick_box
from stages.models import check_backends
from tests.stages.chain import CLIPS, make_stage, run_stage
from tests.tiny_models import grounding_dino_dir, real_weights, sam2_dir
from workers.pools import attach, start_pools

STAGE = "mask"


@pytest.fixture(scope="module")
def dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("grounded")
    return grounding_dino_dir(root / "Tiny-GDino"), sam2_dir(root / "Tiny-SAM2")


def _config(dirs, **extra):
    # random weights score every box about alike: threshold 0 lets the prior do the choosing
    return {**dict(backend="grounded-sam2", grounding_dino_dir=str(dirs[0]), sam2_dir=str(dirs[1]),
                   box_threshold=0.0, box_reach_palms=2.0, detector_short_side=180), **extra}


def _item(tips=(50, 50), reach=10.0, hand=None):
    return GroundingItem(np.zeros((100, 100, 3), np.uint8), "cup .", np.asarray(tips, float), reach,
                         None if hand is None else np.asarray(hand, float))


def test_prompt_follows_grounding_dino_convention():
    assert detector_prompt("Coffee Mug") == "coffee mug ." and detector_prompt(None) == "object ."


def test_box_prior_keeps_the_best_box_near_the_tips_and_not_the_hand():
    boxes = np.array([[0, 0, 10, 10], [45, 45, 60, 60], [40, 40, 70, 70], [55, 0, 65, 42]], float)
    assert box_distance(boxes, np.array([50.0, 50.0])).tolist() == pytest.approx([np.hypot(40, 40), 0, 0, np.hypot(5, 8)])
    scores = np.array([0.9, 0.5, 0.6, 0.7])
    assert pick_box(boxes, scores, _item(), 0.3, 0.6)[0] == 3  # the far box is out; 0.7 wins among the near
    assert pick_box(boxes, scores, _item(hand=[55, 0, 65, 42]), 0.3, 0.6)[0] == 2  # that one is the hand
    k, why = pick_box(boxes, scores, _item(tips=(200, 200)), 0.3, 0.6)
    assert k is None and "no 'cup' box near the hand's contact region (4 of 4 boxes" in why


def test_grounded_sam2_masks_every_clip(chain, dirs):
    events = chain.input_of(STAGE)
    result = run_stage(MaskStage, chain.context, events, **_config(dirs))
    assert len(result.outputs) + len(result.rejects) == CLIPS
    assert result.outputs, result.rejects  # random weights still give SAM2 logits of both signs
    for out in result.outputs:
        mask = decode_mask(out.mask_p)
        assert mask.shape == (out.height, out.width) and mask.any()
        assert out.mask_source == "grounded-sam2:Tiny-GDino+Tiny-SAM2"
    for r in result.rejects:
        assert r.reason.startswith("grounded-sam2: ")


def test_no_box_near_the_hand_is_a_reject_not_a_guess(chain, dirs):
    result = run_stage(MaskStage, chain.context, chain.input_of(STAGE)[:1], **_config(dirs, box_threshold=1.0))
    # (a random model's logit can saturate the sigmoid at 1.0 in float32: count not asserted)
    assert result.outputs == [] and "box near the hand's contact region" in result.rejects[0].reason


def test_grounded_sam2_through_its_pool(ray_session, chain, dirs):
    events = chain.input_of(STAGE)
    local = run_stage(MaskStage, chain.context, events, **_config(dirs))
    cfg = load_config(None, [f"mask.{k}={v!r}" if isinstance(v, str) else f"mask.{k}={v}"
                             for k, v in _config(dirs).items()])
    pools = start_pools(cfg, stage_keys(cfg), STAGES)
    try:
        stage = make_stage(MaskStage, chain.context, **_config(dirs))
        stage.context.chain_key = stage_keys(cfg)["mask"]
        result = attach(stage).process_batch(events)
        (stats,) = pools.stats()["mask/grounded-sam2"]
    finally:
        pools.close()
        chain.context.chain_key = "tests-chain"
    assert stats["calls"] == 1 and stats["items"] == CLIPS  # the shard's frames in one batch
    assert [o.event_id for o in result.outputs] == [o.event_id for o in local.outputs]
    for a, b in zip(local.outputs, result.outputs):
        assert (decode_mask(a.mask_p) != decode_mask(b.mask_p)).mean() < 0.01


def test_missing_checkpoints_are_named(tmp_path, dirs):
    cfg = load_config(None, ["mask.backend=grounded-sam2", f"mask.grounding_dino_dir={dirs[0]}"])
    with pytest.raises(ConfigError, match=r"mask backend 'grounded-sam2': SAM2 weights: set mask.sam2_dir"):
        check_backends(cfg, STAGES)


@pytest.mark.gpu
def test_real_grounded_sam2(chain):
    gd = real_weights("H2A_GROUNDING_DINO_DIR", "GroundingDINO")
    sam = real_weights("H2A_SAM2_DIR", "SAM2")
    result = run_stage(MaskStage, chain.context, chain.input_of(STAGE), backend="grounded-sam2",
                       grounding_dino_dir=str(gd), sam2_dir=str(sam))
    assert result.outputs and all(decode_mask(o.mask_p).any() for o in result.outputs)
