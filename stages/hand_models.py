"""A hand mesh as a ``hand`` backend (a model backend: served by an actor pool, batched).

``hamer``: the user-installed HaMeR (github.com/geopavlakos/hamer, its ``hamer`` package and
checkpoint; ``hand.hamer_checkpoint``) regresses MANO parameters and a weak-perspective camera
from a crop around the hand (the crop box from the record's joints at I_c: the sidecar's or the
hand estimator's); the camera is brought into the clip's camera with the clip's own focal length
(not HaMeR's assumed 5000 px at 256); smplx's MANO layer with the user's ``MANO_RIGHT.pkl``
(``hand.mano_dir``) gives the mesh (human2afford/mano.py): the joints (fingertips from vertex
regions) and the palm normal, which the ``pose`` stage uses as it uses joints. A left hand is
HaMeR's mirrored right hand, mirrored back.

``wilor``: WiLoR, HaMeR's interface with its own weights (:class:`WilorHand`).

Tested here: the requirements (HaMeR and WiLoR are not installable without their own downloads) and
the MANO mesh (tests/human2afford/test_mano.py); the HaMeR call itself only where it is installed.
"""
from __future__ import annotations

from pathlib import Path
import numpy as np

from human2afford.config import HandConfig
from human2afford.geometry import project
from human2afford.media import decode_rgb
from schemas import HandRecord, MaskRecord
from stages.base import Reject
from stages.common import Hand, hand_record, hands_by_frame, intrinsics
from stages.models import ModelBackend, missing_packages, missing_path, working_directory


# what HaMeR's code reads relative to the working directory (CACHE_DIR_HAMER = "./_DATA"): the MANO
# model its config names and the mean MANO parameters its head starts from
HAMER_DATA = ("_DATA/data/mano/MANO_RIGHT.pkl", "_DATA/data/mano_mean_params.npz")


def hamer_root(config: HandConfig) -> Path | None:
    """The directory holding HaMeR's ``_DATA``: ``hand.hamer_dir``, else the one above the
    checkpoint's ``_DATA`` (``<clone>/_DATA/hamer_ckpts/checkpoints/hamer.ckpt``); None when neither."""
    if config.hamer_dir:
        return Path(config.hamer_dir).expanduser().resolve()
    if not config.hamer_checkpoint:
        return None
    for parent in Path(config.hamer_checkpoint).expanduser().resolve().parents:
        if parent.name == "_DATA":
            return parent.parent
    return None


def camera_translation(cam: np.ndarray, box_center: np.ndarray, box_size: float, image_wh: tuple[int, int],
                       fx: float, cx: float, cy: float) -> np.ndarray:
    """HaMeR's weak-perspective crop camera (s, tx, ty) -> the hand's translation (3,) metres in
    the clip's camera (its cam_crop_to_full, with the clip's focal and principal point)."""
    s, tx, ty = cam
    bs = box_size * s + 1e-9
    return np.array([2 * (box_center[0] - cx) / bs + tx, 2 * (box_center[1] - cy) / bs + ty, 2 * fx / bs])


class HamerHand(ModelBackend):
    config: HandConfig
    needs = ("HaMeR installed from github.com/geopavlakos/hamer with its checkpoint (_DATA/hamer_ckpts/"
             "checkpoints/hamer.ckpt, from its fetch_demo_data.sh) in hand.hamer_checkpoint, and MANO_RIGHT.pkl "
             "(mano.is.tue.mpg.de, registration) in hand.mano_dir")

    def requirements(self) -> list[str]:
        problems = (missing_packages("hamer", "chumpy")  # chumpy: real MANO pickles hold chumpy arrays
                    + missing_path(self.config.hamer_checkpoint, "HaMeR checkpoint", "hand.hamer_checkpoint")
                    + missing_path(self.config.mano_dir, "MANO model", "hand.mano_dir", "MANO_RIGHT.pkl"))
        if self.config.hamer_checkpoint and Path(self.config.hamer_checkpoint).expanduser().exists():
            config_yaml = Path(self.config.hamer_checkpoint).expanduser().parent.parent / "model_config.yaml"
            if not config_yaml.exists():
                problems.append(f"HaMeR model config: {config_yaml} is missing (it comes with the checkpoint)")
            root = hamer_root(self.config)
            if root is None:
                problems.append("HaMeR data: set hand.hamer_dir (the directory holding HaMeR's _DATA; the checkpoint "
                                "is not inside one)")
            else:
                problems += missing_path(str(root), "HaMeR data", "hand.hamer_dir", *HAMER_DATA)
        return problems

    def load(self, device: str) -> None:
        import torch
        from hamer.models import load_hamer

        self.torch, self.device = torch, device
        checkpoint = str(Path(self.config.hamer_checkpoint).expanduser().resolve())
        with working_directory(hamer_root(self.config)):  # HaMeR reads ./_DATA (its CACHE_DIR_HAMER)
            self.model, self.model_cfg = load_hamer(checkpoint)
        self.model = self.model.to(device).eval()

    def setup(self) -> None:
        self._mano = None

    def _mano_pickle(self) -> Path:
        return Path(self.config.mano_dir).expanduser() / "MANO_RIGHT.pkl"

    def _crop_dataset(self):
        """The ViTDetDataset class that crops the hand as the model was trained."""
        from hamer.datasets.vitdet_dataset import ViTDetDataset
        return ViTDetDataset

    def prepare(self, record: MaskRecord) -> list[dict]:
        ViTDetDataset = self._crop_dataset()
        hand = hands_by_frame(record, record.hand_side).get(record.contact_frame)
        if hand is None:
            raise Reject(f"{self.name}: no {record.hand_side} hand box at the contact frame {record.contact_frame}")
        box = np.concatenate([hand.joints_uv.min(axis=0), hand.joints_uv.max(axis=0)])[None]
        bgr = np.ascontiguousarray(decode_rgb(record.rgb_c)[..., ::-1])
        dataset = ViTDetDataset(self._model_cfg(), bgr, box, np.array([record.hand_side == "right"], float),
                                rescale_factor=self.config.hamer_box_scale)
        item = dataset[0]
        return [{k: np.asarray(item[k]) for k in ("img", "box_center", "box_size", "img_size", "right")}]

    def _model_cfg(self):
        if not hasattr(self, "model_cfg"):
            from hamer.configs import get_config
            self.model_cfg = get_config(str(Path(self.config.hamer_checkpoint).parent.parent / "model_config.yaml"),
                                        update_cachedir=True)
        return self.model_cfg

    def batch_infer(self, items: list[dict]) -> list[dict]:
        torch = self.torch
        batch = {k: torch.as_tensor(np.stack([it[k] for it in items])).to(self.device) for k in items[0]}
        with torch.inference_mode():
            out = self.model(batch)
        params = out["pred_mano_params"]
        return [{"global_orient": params["global_orient"][i].cpu().numpy(), "hand_pose": params["hand_pose"][i].cpu().numpy(),
                 "betas": params["betas"][i].cpu().numpy(), "cam": out["pred_cam"][i].cpu().numpy(),
                 "box_center": items[i]["box_center"], "box_size": float(items[i]["box_size"])} for i in range(len(items))]

    def finish(self, record: MaskRecord, outputs: list[dict]) -> list[HandRecord]:
        from human2afford.mano import ManoHand

        (o,) = outputs
        if self._mano is None:
            self._mano = ManoHand(self._mano_pickle(), "right")
        k = intrinsics(record)
        cam = np.asarray(o["cam"], np.float64).copy()
        mirrored = record.hand_side == "left"
        if mirrored:
            cam[1] = -cam[1]  # HaMeR ran on the flipped crop
        transl = camera_translation(cam, o["box_center"], o["box_size"], (record.width, record.height), k.fx, k.cx, k.cy)
        mesh = self._mano.mesh(o["global_orient"], o["hand_pose"], o["betas"], np.zeros(3))
        joints, normal = mesh.joints, mesh.palm_normal
        if mirrored:  # a left hand is the mirror image (x -> -x) of the right hand HaMeR saw
            joints, normal = joints * [-1, 1, 1], normal * [-1, 1, 1]
        joints = joints + transl
        hand = Hand(record.contact_frame, record.hand_side, joints, project(joints, *k.as_tuple()))
        out = hand_record(record, hand, None, self.name)
        return [out.model_copy(update={"palm_normal_cam_c": normal.tolist()})]


# the packages WiLoR's model code imports (its requirements.txt; ultralytics only for its demo's detector)
WILOR_PACKAGES = ("pytorch_lightning", "timm", "yacs", "skimage", "pyrender", "smplx", "chumpy")
WILOR_FILES = ("wilor/models/__init__.py", "pretrained_models/model_config.yaml", "pretrained_models/wilor_final.ckpt",
               "mano_data/MANO_RIGHT.pkl")


class WilorHand(HamerHand):
    """WiLoR (github.com/rolpotamias/WiLoR), HaMeR's interface with its own weights: the same crop
    (its ViTDetDataset), the same outputs (``pred_mano_params`` as rotation matrices and the
    weak-perspective ``pred_cam``), so everything after the model is HaMeR's. WiLoR is a clone,
    not a package: ``hand.wilor_dir`` goes on ``sys.path``; its loader reads ``./mano_data/``
    relative to the working directory, so the model is loaded from inside the clone. The hand box
    comes from the record's joints (WiLoR's YOLO detector is not needed)."""

    needs = ("a clone of github.com/rolpotamias/WiLoR with its requirements installed, "
             "pretrained_models/wilor_final.ckpt (huggingface.co/spaces/rolpotamias/WiLoR) and mano_data/MANO_RIGHT.pkl "
             "in it, in hand.wilor_dir; MANO_RIGHT.pkl also in hand.mano_dir (defaults to the clone's mano_data)")

    def requirements(self) -> list[str]:
        return (missing_packages(*WILOR_PACKAGES)
                + missing_path(self.config.wilor_dir, "WiLoR clone", "hand.wilor_dir", *WILOR_FILES)
                + (missing_path(self.config.mano_dir, "MANO model", "hand.mano_dir", "MANO_RIGHT.pkl")
                   if self.config.mano_dir else []))

    @property
    def clone(self) -> Path:
        return Path(self.config.wilor_dir).expanduser().resolve()

    def _on_path(self) -> None:
        import sys

        if str(self.clone) not in sys.path:
            sys.path.insert(0, str(self.clone))

    def load(self, device: str) -> None:
        import torch

        self._on_path()
        from wilor.models import load_wilor

        self.torch, self.device = torch, device
        with working_directory(self.clone):  # load_wilor points MANO at ./mano_data/
            self.model, self.model_cfg = load_wilor(str(self.clone / WILOR_FILES[2]), str(self.clone / WILOR_FILES[1]))
        self.model = self.model.to(device).eval()

    def _model_cfg(self):
        if not hasattr(self, "model_cfg"):
            self._on_path()
            from wilor.configs import get_config
            self.model_cfg = get_config(str(self.clone / WILOR_FILES[1]), update_cachedir=True)
        return self.model_cfg

    def _crop_dataset(self):
        self._on_path()
        from wilor.datasets.vitdet_dataset import ViTDetDataset
        return ViTDetDataset

    def _mano_pickle(self) -> Path:
        return super()._mano_pickle() if self.config.mano_dir else self.clone / WILOR_FILES[3]
