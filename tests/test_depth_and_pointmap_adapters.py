"""Depth-estimator and pointmap adapters, on tiny models the tests build, plus the
classical pop-up prior."""

import textwrap

import numpy as np
import pytest
import torch

from glados.settings.files import load_config
from glados.priors import PriorError, build_priors
from glados.priors.adapters.dust3r import dust3r_preprocess, uncrop_map
from glados.priors.classical.depth import popup_depth
from glados.geometry.panorama import default_K

from helpers.images import textured


def test_popup_depth_is_a_floor_below_walls_below_sky():
    H, W = 120, 160
    img = np.zeros((H, W, 3), np.uint8)
    img[:30] = (120, 170, 230)       # sky
    img[30:80] = (150, 120, 100)     # building
    img[80:] = (90, 90, 90)          # street
    img[80:82] = (20, 20, 20)        # the kerb line where the building meets the street
    rng = np.random.default_rng(0)
    img = np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8)  # photo-like grain
    d = popup_depth(img, default_K(W, H, 0.9))
    assert np.all(np.isfinite(d)) and np.all(d > 0)
    col = d[:, W // 2]
    assert col[5] > 2 * col[60]             # the sky is far
    assert col[100] > col[115] > col[118]   # the floor comes closer towards the bottom
    assert abs(col[50] / col[70] - 1) < 0.2  # the wall stands upright


def _tiny_depth_pro(folder):
    from transformers import DepthProConfig, DepthProForDepthEstimation

    dino = dict(model_type="dinov2", num_hidden_layers=2, hidden_size=16, num_attention_heads=2, patch_size=8,
                image_size=32)
    cfg = DepthProConfig(patch_size=32, fusion_hidden_size=8, intermediate_hook_ids=[1, 0],
                         intermediate_feature_dims=[8, 8], scaled_images_ratios=[0.5, 1.0],
                         scaled_images_overlap_ratios=[0.0, 0.25], scaled_images_feature_dims=[8, 8], use_fov_model=True,
                         image_model_config=dino, patch_model_config=dino, fov_model_config=dino)
    torch.manual_seed(0)
    DepthProForDepthEstimation(cfg).save_pretrained(str(folder))
    return folder


def _tiny_depth_anything(folder):
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config

    cfg = DepthAnythingConfig(
        backbone_config=Dinov2Config(hidden_size=16, num_hidden_layers=4, num_attention_heads=2, intermediate_size=32,
                                     patch_size=14, image_size=28, out_indices=[1, 2, 3, 4], reshape_hidden_states=False),
        reassemble_hidden_size=16, neck_hidden_sizes=[8, 8, 16, 16], fusion_hidden_size=8, head_hidden_size=8,
        depth_estimation_type="metric", max_depth=20)
    torch.manual_seed(0)
    DepthAnythingForDepthEstimation(cfg).save_pretrained(str(folder))
    return folder


@pytest.mark.parametrize("maker", [_tiny_depth_pro, _tiny_depth_anything])
def test_transformers_depth_adapters_run_tiny_models(tmp_path, maker):
    folder = maker(tmp_path / "depth")
    prior = build_priors(load_config("cpu", priors=[f"depth=transformers:{folder}"])).depth
    img = torch.from_numpy(textured(72, 48, seed=1).astype(np.float32) / 255)
    d = prior.depth(img)
    assert d.shape == (48, 72) and torch.isfinite(d).all() and (d > 0).all()
    K = default_K(72, 48, 0.9)
    assert prior.depth(img, K).shape == (48, 72)


def test_transformers_depth_refuses_other_models(tmp_path):
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "config.json").write_text('{"model_type": "bert"}')
    with pytest.raises(PriorError):
        build_priors(load_config("cpu", priors=[f"depth=transformers:{tmp_path / 'm'}"])).depth


def _onnx_depth_model(path):
    import onnx
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, ["N", 3, "H", "W"])
    y = helper.make_tensor_value_info("predicted_depth", TensorProto.FLOAT, ["N", "H", "W"])
    mean = helper.make_node("ReduceMean", ["pixel_values", "axes"], ["m"], keepdims=0)
    axes = helper.make_tensor("axes", TensorProto.INT64, [1], [1])
    two = helper.make_tensor("two", TensorProto.FLOAT, [], [2.0])
    add = helper.make_node("Add", ["m", "two"], ["predicted_depth"])  # "depth" = mean normalised value + 2
    graph = helper.make_graph([mean, add], "tiny_depth", [x], [y], initializer=[axes, two])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)], ir_version=9)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def test_onnx_depth_reads_the_model_and_applies_the_configured_normalisation(tmp_path):
    path = _onnx_depth_model(tmp_path / "d.onnx")
    cfg = load_config("cpu", priors=[f"depth=onnx:{path}"])
    cfg.prior_options = {"depth": {"output": "depth", "mean": [0.5, 0.5, 0.5], "std": [0.5, 0.5, 0.5], "size": 28}}
    prior = build_priors(cfg).depth
    level = 153 / 255  # exact in 8 bits
    d = prior.depth(torch.full((30, 40, 3), level))
    assert d.shape == (30, 40)
    assert torch.allclose(d, torch.full_like(d, (level - 0.5) / 0.5 + 2.0), atol=1e-4)


@pytest.mark.parametrize("size,expect", [((640, 480), (512, 384)), ((500, 500), (512, 384)), ((300, 700), (208, 512))])
def test_dust3r_preprocessing_crops_like_dust3r_and_maps_back(size, expect):
    W, H = size
    img = (np.random.default_rng(0).random((H, W, 3)) * 255).astype(np.uint8)
    x, crop = dust3r_preprocess(img, 512)
    assert (x.shape[3], x.shape[2]) == expect
    assert x.min() >= -1 and x.max() <= 1
    assert crop.box[2] % 16 == 0 and crop.box[3] % 16 == 0
    marker = np.zeros((x.shape[2], x.shape[3]), np.float32)
    marker[:, :] = 1.0
    back = uncrop_map(marker, crop)
    assert back.shape == (H, W)
    # pixels outside the crop carry no information, inside they do
    x0, y0, w, h = crop.box
    s = crop.scale
    assert back[int((y0 + h / 2) / s), int((x0 + w / 2) / s)] == 1.0
    if x0 > 0:
        assert back[H // 2, 0] == 0.0


def _fake_dust3r_repo(root):
    """A stand-in for the network call only: the adapter's own code runs for real."""
    pkg = root / "dust3r"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "model.py").write_text(textwrap.dedent('''
        class AsymmetricCroCo3DStereo:
            loaded = []
            @classmethod
            def from_pretrained(cls, path):
                cls.loaded.append(path)
                return cls()
            def to(self, device):
                return self
            def eval(self):
                return self
    '''))
    (pkg / "inference.py").write_text(textwrap.dedent('''
        import torch
        def inference(pairs, model, device, batch_size=1, verbose=True):
            v1, v2 = pairs[0]
            h1, w1 = v1["img"].shape[2:]
            h2, w2 = v2["img"].shape[2:]
            def plane(h, w, z):
                v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
                return torch.stack([(u - w / 2) / 300 * z, (v - h / 2) / 300 * z, torch.full_like(u, z)], -1)[None]
            return {"pred1": {"pts3d": plane(h1, w1, 2.0), "conf": torch.full((1, h1, w1), 3.0)},
                    "pred2": {"pts3d_in_other_view": plane(h2, w2, 2.5), "conf": torch.full((1, h2, w2), 2.0)}}
    '''))
    return root


def test_dust3r_adapter_loads_the_clone_and_maps_pointmaps_to_our_pixels(tmp_path):
    repo = _fake_dust3r_repo(tmp_path / "dust3r-clone")
    ckpt = tmp_path / "DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth"
    ckpt.write_bytes(b"weights")
    cfg = load_config("cpu", priors=[f"pointmap=dust3r:{repo}"])
    cfg.prior_options = {"pointmap": {"checkpoint": str(ckpt)}}
    pm = build_priors(cfg).pointmap
    a = torch.from_numpy(textured(640, 480, seed=1).astype(np.float32) / 255)
    b = torch.from_numpy(textured(500, 500, seed=2).astype(np.float32) / 255)
    out = pm.pair(a, b)
    assert out.pts_i.shape == (480, 640, 3) and out.pts_j.shape == (500, 500, 3)
    assert np.allclose(out.pts_i[..., 2][out.conf_i > 0], 2.0)
    assert np.allclose(out.conf_i[out.conf_i > 0], 2.0)  # 1 + exp(x) -> exp(x)
    assert (out.conf_j == 0).any() and (out.conf_j > 0).any()  # the 4:3 crop of the square image
    assert out.info["crop_j"]["box"][3] * 4 == out.info["crop_j"]["box"][2] * 3
    missing = load_config("cpu", priors=[f"pointmap=dust3r:{repo}"])
    missing.prior_options = {"pointmap": {"checkpoint": str(tmp_path / "nope.pth")}}
    with pytest.raises(PriorError) as err:
        build_priors(missing).pointmap
    assert "nope.pth" in str(err.value)
