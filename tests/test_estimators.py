"""Pluggable perception estimators: the registry, the relative-depth scale from the hands, and
the transformers adapters run end to end on tiny randomly initialised models saved to a folder
(no network, no downloaded weights)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from dexman import perception
from dexman.errors import DemoError, DexmanError
from dexman.perception import estimators
from dexman.sources import load_demo, synthetic

SMALL = dict(frames=20, image_size=(120, 160))


def tiny_depth_anything(folder: Path) -> Path:
    """A Depth Anything model (DINOv2 backbone, DPT head) of a few thousand random weights,
    with its image processor, written by ``save_pretrained`` as a released model is."""
    torch = pytest.importorskip("torch")
    tf = pytest.importorskip("transformers")
    backbone = tf.Dinov2Config(
        hidden_size=16, num_hidden_layers=4, num_attention_heads=2, intermediate_size=32,
        patch_size=14, image_size=56, out_features=["stage1", "stage2", "stage3", "stage4"],
        reshape_hidden_states=False,
    )  # fmt: skip
    cfg = tf.DepthAnythingConfig(
        backbone_config=backbone, reassemble_hidden_size=16, neck_hidden_sizes=[8, 8, 16, 16],
        fusion_hidden_size=8, head_hidden_size=8, patch_size=14,
        depth_estimation_type="relative",
    )  # fmt: skip
    torch.manual_seed(0)
    tf.DepthAnythingForDepthEstimation(cfg).save_pretrained(folder)
    tf.DPTImageProcessor(
        do_resize=True, size={"height": 56, "width": 56}, keep_aspect_ratio=True,
        ensure_multiple_of=14, do_normalize=True, image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
    ).save_pretrained(folder)  # fmt: skip
    return folder


def tiny_sam2(folder: Path) -> Path:
    """A SAM2 video model (Hiera backbone, memory attention) with 256-pixel inputs and small
    widths, random weights, and its processor, written by ``save_pretrained``."""
    torch = pytest.importorskip("torch")
    tf = pytest.importorskip("transformers")
    from transformers.models.sam2.configuration_sam2 import Sam2HieraDetConfig, Sam2VisionConfig
    from transformers.models.sam2.image_processing_sam2_fast import Sam2ImageProcessorFast
    from transformers.models.sam2_video.configuration_sam2_video import (
        Sam2VideoMaskDecoderConfig,
        Sam2VideoPromptEncoderConfig,
    )
    from transformers.models.sam2_video.video_processing_sam2_video import (
        Sam2VideoVideoProcessor,
    )

    # The memory attention reads 64-channel memories (fixed in the model), and object pointers
    # are split into memory-sized parts: the hidden width is a multiple of 64 above it.
    S, hidden = 256, 128
    backbone = Sam2HieraDetConfig(
        hidden_size=12, num_attention_heads=1, image_size=[S, S], blocks_per_stage=[1, 2, 1, 1],
        embed_dim_per_stage=[12, 24, 48, 96], num_attention_heads_per_stage=[1, 1, 1, 1],
        window_size_per_stage=[8, 4, 4, 4], global_attention_blocks=[2],
        window_positional_embedding_background_size=[4, 4],
    )  # fmt: skip
    vision = Sam2VisionConfig(
        backbone_config=backbone, backbone_channel_list=[96, 48, 24, 12],
        backbone_feature_sizes=[[S // 4] * 2, [S // 8] * 2, [S // 16] * 2], fpn_hidden_size=hidden,
    )  # fmt: skip
    cfg = tf.Sam2VideoConfig(
        vision_config=vision,
        prompt_encoder_config=Sam2VideoPromptEncoderConfig(
            hidden_size=hidden, image_size=S, patch_size=16, mask_input_channels=4
        ),
        mask_decoder_config=Sam2VideoMaskDecoderConfig(
            hidden_size=hidden, mlp_dim=64, num_attention_heads=2, iou_head_hidden_dim=hidden
        ),
        image_size=S, num_maskmem=3, memory_attention_hidden_size=hidden,
        memory_attention_num_layers=1, memory_attention_feed_forward_hidden_size=64,
        memory_attention_rope_feat_sizes=[S // 16, S // 16], memory_encoder_hidden_size=hidden,
        memory_encoder_output_channels=64, mask_downsampler_embed_dim=hidden,
        memory_fuser_num_layers=1, memory_fuser_embed_dim=hidden,
        memory_fuser_intermediate_dim=64,
    )  # fmt: skip
    torch.manual_seed(0)
    tf.Sam2VideoModel(cfg).save_pretrained(folder)
    tf.Sam2VideoProcessor(
        image_processor=Sam2ImageProcessorFast(
            size={"height": S, "width": S}, mask_size={"height": S // 4, "width": S // 4}
        ),
        video_processor=Sam2VideoVideoProcessor(size={"height": S, "width": S}),
        target_size=S,
        point_pad_value=-10,
    ).save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    return {"depth": tiny_depth_anything(root / "da"), "masks": tiny_sam2(root / "sam2")}


def test_the_registry_names_what_it_has():
    assert "mediapipe" in estimators.names("hands")
    assert {"depth-anything"} <= set(estimators.names("depth"))
    assert {"grabcut", "sam2"} <= set(estimators.names("masks"))
    with pytest.raises(DexmanError, match=r"not one of \['depth-anything'"):
        estimators.create("depth", "zoedepth")
    with pytest.raises(DexmanError, match="kind"):
        estimators.create("normals", "x")
    seen = []
    estimators.register("depth", "constant", lambda model=None, device="cpu": seen.append(1))
    try:
        estimators.create("depth", "constant")
        assert seen == [1]
    finally:
        estimators._REGISTRY["depth"].pop("constant")


def test_a_missing_model_folder_is_named(tmp_path):
    pytest.importorskip("transformers")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DexmanError, match=r"cannot load the model from folder .*empty"):
        estimators.create("depth", "depth-anything", str(empty))


def test_relative_depth_takes_its_metric_scale_from_the_hands():
    rng = np.random.default_rng(0)
    K = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])
    T, H, W = 5, 120, 160
    true = 0.5 + 0.4 * rng.random((T, H, W))
    hands = np.zeros((T, 2, 21, 3))
    valid = np.zeros((T, 2), bool)
    valid[:, 1] = True
    for t in range(T):
        u, v = rng.integers(10, W - 10, 21), rng.integers(10, H - 10, 21)
        z = true[t, v, u] + perception.depth.FINGER_RADIUS
        hands[t, 1] = np.c_[(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z]
    disparity = 3.0 / true - 1.5  # an estimator's relative inverse depth: scale and shift
    # A few keypoints hidden behind something nearer: the robust fit leaves them out.
    hands[0, 1, :3, 2] += 0.2
    depth, (a, b) = perception.disparity_to_depth(disparity, hands, valid, K)
    assert a == pytest.approx(1 / 3, rel=1e-3) and b == pytest.approx(0.5, rel=1e-3)
    assert np.abs(depth - true).max() < 1e-6
    with pytest.raises(DemoError, match="disparity does not grow"):
        perception.disparity_to_depth(-disparity, hands, valid, K)
    with pytest.raises(DemoError, match="hand keypoints"):
        perception.disparity_to_depth(disparity, hands, np.zeros_like(valid), K)


def test_the_adapters_run_on_models_from_a_folder(models):
    frames = (np.random.default_rng(0).random((3, 120, 160, 3)) * 255).astype(np.uint8)
    da = estimators.create("depth", "depth-anything", str(models["depth"]))
    out = da(frames)
    assert out.values.shape == (3, 120, 160) and out.kind == "disparity"
    assert np.isfinite(out.values).all() and str(models["depth"]) in out.source
    sam = estimators.create("masks", "sam2", str(models["masks"]))
    first = np.zeros((120, 160), bool)
    first[40:80, 60:100] = True
    masks = sam(frames, first)
    assert masks.shape == (3, 120, 160) and masks.dtype == bool and masks[0][first].all()


def test_perception_runs_end_to_end_through_sam2(models, tmp_path):
    """A demo with only its first mask: SAM2 from a folder propagates it, perception goes on to
    the end, and the provenance (saved with the track) names the model."""
    p = synthetic.generate(synthetic.SynthSpec(**SMALL, masks=False), tmp_path / "d")
    cfg = perception.PerceptionConfig(masks="sam2", mask_model=str(models["masks"]))
    tr = perception.perceive(load_demo(p), cfg)
    assert tr.masks.shape == (SMALL["frames"], *SMALL["image_size"])
    assert tr.provenance["masks"] == f"sam2:{models['masks']}: propagated from the first of masks/"
    assert tr.provenance["hands"] == "hands.npz" and tr.provenance["depth"] == "depth/"
    back = perception.HandObjectTrack.load(_saved(tr, tmp_path / "track"))
    assert back.provenance == tr.provenance


def test_a_depth_model_from_a_folder_reaches_the_hand_scale(models, tmp_path):
    """A demo without depth, through Depth Anything from a folder: its disparity, of the
    frames' shape, goes to the hand-scale fit. Random weights estimate nothing useful, so the
    fit either makes it metric (and perception ends) or refuses it by name; which one depends
    on the weights, and either shows the adapter's output was used."""
    p = synthetic.generate(synthetic.SynthSpec(**SMALL), tmp_path / "d")
    shutil.rmtree(p / "depth")
    cfg = perception.PerceptionConfig(depth="depth-anything", depth_model=str(models["depth"]))
    try:
        tr = perception.perceive(load_demo(p), cfg)
    except DemoError as exc:
        assert "disparity does not grow towards the hands" in str(exc)
        return
    assert tr.provenance["depth"] == (
        f"depth-anything:{models['depth']} (relative; metric by the hands, App. A.2)"
    )


def _saved(track, folder):
    track.save(folder)
    return folder


def test_provenance_names_every_source(tmp_path):
    p = synthetic.generate(synthetic.SynthSpec(**SMALL), tmp_path / "d")
    tr = perception.perceive(load_demo(p))
    assert tr.provenance == {
        "intrinsics": "intrinsics.json",
        "hands": "hands.npz",
        "masks": "masks/",
        "hand_masks": "hand_masks/",
        "person": "none",
        "depth": "depth/",
        "mesh": "object.obj",
        "object_poses": "tracked (ours: point tracks, RANSAC Kabsch, ICP)",
        "body": "body.npz",
    }
    with pytest.raises(DemoError, match="no depth"):
        shutil.rmtree(p / "depth")
        perception.perceive(load_demo(p))
    with pytest.raises(DemoError, match="hands=sidecar"):
        (p / "hands.npz").unlink()
        perception.perceive(load_demo(p), perception.PerceptionConfig(hands="sidecar"))


def test_a_registered_relative_depth_estimator_is_scaled_by_the_hands(tmp_path):
    """A plugin registered by name stands in the depth step; its relative output (the true
    inverse depth, scaled and shifted, as a monocular model's) is made metric by the hands."""
    p = synthetic.generate(synthetic.SynthSpec(**SMALL, hand_jitter=0.001), tmp_path / "d")
    true = np.load(p / "truth.npz")["depth"].astype(np.float64)
    shutil.rmtree(p / "depth")

    class Relative:
        source = "relative-truth"

        def __init__(self, model=None, device="cpu"):
            pass

        def __call__(self, frames):
            disp = np.where(true > 0, 2.0 / np.maximum(true, 1e-6) - 1.0, 0.0)
            return estimators.DepthEstimate(disp, "disparity", self.source)

    estimators.register("depth", "relative-truth", Relative)
    try:
        tr = perception.perceive(load_demo(p), perception.PerceptionConfig(depth="relative-truth"))
    finally:
        estimators._REGISTRY["depth"].pop("relative-truth")
    assert tr.provenance["depth"].startswith("relative-truth (relative; metric by the hands")
    t = np.load(p / "truth.npz")
    from dexman import geom

    err = geom.add_s(tr.T_cam_obj, t["T_cam_obj"], t["vertices"], align=False)
    assert geom.auc(err, 0.10) > 0.8
    assert tr.table_height == pytest.approx(0.75, abs=0.02)


def test_an_rgb_hand_estimators_hands_are_placed_on_the_depth(tmp_path):
    """A hand estimator that, like one working from colour alone, puts the hands 4 cm too far
    away: with the recording's depth they are moved back onto it along their rays."""
    spec = synthetic.SynthSpec(**SMALL, hand_jitter=0.002, hand_depth_bias=0.04)
    p = synthetic.generate(spec, tmp_path / "d")
    with np.load(p / "hands.npz") as z:
        biased, valid = z["keypoints"], z["valid"]
    (p / "hands.npz").unlink()

    class FromColour:
        source = "from-colour"

        def __init__(self, model=None, device="cpu"):
            pass

        def __call__(self, frames, K):
            return biased, valid

    estimators.register("hands", "from-colour", FromColour)
    try:
        tr = perception.perceive(load_demo(p), perception.PerceptionConfig(hands="from-colour"))
    finally:
        estimators._REGISTRY["hands"].pop("from-colour")
    assert tr.provenance["hands"].startswith("from-colour, sized and placed on the depth: ")
    true = np.load(p / "truth.npz")["hands_cam"]
    ok = tr.hand_valid & valid
    before = np.abs(biased[ok][..., 2] - true[ok][..., 2]).mean()
    after = np.abs(tr.hands_cam[ok][..., 2] - true[ok][..., 2]).mean()
    assert before > 0.035 and after < 0.012
