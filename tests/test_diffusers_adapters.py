"""The diffusers adapters, run end to end with tiny random pipelines the tests build."""

import numpy as np
import pytest
import torch

from glados.settings.files import load_config
from glados.priors import build_priors
from glados.priors.classical.anchor import compose_anchor, fov_layouts
from glados.geometry.panorama import default_K
from glados.priors.manager import MODELS

from helpers.images import textured
from helpers.tiny_models import save_tiny_sd_inpaint


@pytest.fixture(scope="session")
def tiny_sd_dir(tmp_path_factory):
    return save_tiny_sd_inpaint(tmp_path_factory.mktemp("models") / "tiny-sd-inpaint")


def _t(rgb):
    return torch.from_numpy(rgb.astype(np.float32) / 255.0)


def test_diffusers_anchor_generator_paints_only_the_gap(tiny_sd_dir):
    cfg = load_config("cpu", priors=[f"anchor=diffusers:{tiny_sd_dir}"])
    cfg.prior_options = {"anchor": {"steps": 2, "guidance": 1.0}}
    gen = build_priors(cfg).anchor
    a, b = textured(96, 64, seed=1), textured(96, 64, seed=2)
    cands = [c.image for c in gen.generate(_t(a), _t(b), "a corridor", 2, seed=3)]
    again = [c.image for c in gen.generate(_t(a), _t(b), "a corridor", 2, seed=3)]
    assert len(cands) == 2 and all(c.shape == (64, 96, 3) for c in cands)
    assert all(torch.equal(x, y) for x, y in zip(cands, again))
    for c, lay in zip(cands, fov_layouts(cfg.prior_settings.anchor.gap_fractions, 3, 2)):
        canvas, hole, _ = compose_anchor(a, b, default_K(96, 64, 0.9), default_K(96, 64, 0.9), lay)
        out = (c.numpy() * 255 + 0.5).astype(np.uint8)
        assert np.array_equal(out[~hole], canvas[~hole])  # real pixels untouched
        assert np.abs(out[hole].astype(int) - canvas[hole].astype(int)).mean() > 1  # the gap was painted
    key = [k for k in MODELS.resident() if str(tiny_sd_dir) in k]
    assert len(key) == 1 and MODELS.loads[key[0]] == 1  # loaded once, stayed resident


def test_diffusers_inpainter_keeps_unmasked_pixels_bit_exact(tiny_sd_dir):
    cfg = load_config("cpu", priors=[f"inpaint=diffusers:{tiny_sd_dir}"])
    cfg.prior_options = {"inpaint": {"steps": 2, "guidance": 1.0}}
    inp = build_priors(cfg).inpaint
    img = _t(textured(80, 56, seed=5))
    mask = torch.zeros(56, 80, dtype=torch.bool)
    mask[10:40, 20:60] = True
    out = inp.inpaint(img, mask, "grass", seed=1)
    assert torch.equal(out[~mask], img[~mask])
    assert (out[mask] - img[mask]).abs().mean() > 0.01
