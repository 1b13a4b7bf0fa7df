"""A prompt from image evidence: setting, light, colours and materials, facing edges.

Deterministic: k-means with a fixed seed on Lab pixels, colours named by the nearest
entry of a small palette, materials guessed from colour and texture.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ...io.pixels import to_uint8
from ..base import PromptWriter

# (name, sRGB) — a small vocabulary of colour words people actually use for rooms and streets
PALETTE = [
    ("white", (245, 245, 242)), ("light grey", (195, 195, 195)), ("grey", (130, 130, 130)),
    ("dark grey", (70, 70, 72)), ("black", (20, 20, 22)), ("cream", (238, 228, 200)),
    ("beige", (205, 185, 150)), ("tan", (180, 145, 100)), ("brown", (125, 85, 55)),
    ("dark brown", (70, 45, 30)), ("red", (185, 40, 40)), ("terracotta", (190, 95, 65)),
    ("orange", (230, 130, 40)), ("yellow", (230, 205, 60)), ("olive", (120, 120, 60)),
    ("green", (70, 140, 70)), ("dark green", (35, 75, 40)), ("teal", (40, 125, 125)),
    ("sky blue", (135, 185, 230)), ("blue", (50, 90, 170)), ("navy", (30, 40, 85)),
    ("purple", (110, 60, 130)), ("pink", (225, 150, 170)),
]


def _lab(rgb_u8: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb_u8.reshape(-1, 1, 3), cv2.COLOR_RGB2LAB).reshape(-1, 3).astype(np.float32)


_PALETTE_LAB = _lab(np.array([c for _, c in PALETTE], np.uint8))


def colour_name(rgb: np.ndarray) -> str:
    lab = _lab(np.clip(np.asarray(rgb), 0, 255).astype(np.uint8).reshape(1, 3))[0]
    return PALETTE[int(np.argmin(((_PALETTE_LAB - lab) ** 2).sum(1)))][0]


@dataclass
class RegionStats:
    colours: list[tuple[str, float]]   # (name, share) by share
    texture: float                     # mean gradient magnitude (0..255 scale)
    brightness: float                  # mean luminance 0..1
    saturation: float


def region_stats(rgb_u8: np.ndarray, k: int = 4) -> RegionStats:
    pix = rgb_u8.reshape(-1, 3)
    step = max(1, len(pix) // 4000)
    sample = _lab(pix[::step].copy())
    k = min(k, len(sample))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.5)
    cv2.setRNGSeed(0)
    _, labels, centres = cv2.kmeans(sample, k, None, crit, 3, cv2.KMEANS_PP_CENTERS)
    shares = np.bincount(labels.ravel(), minlength=k) / len(labels)
    centres_rgb = cv2.cvtColor(np.clip(centres, 0, 255).astype(np.uint8).reshape(-1, 1, 3), cv2.COLOR_LAB2RGB).reshape(-1, 3)
    named: dict[str, float] = {}
    for c, s in zip(centres_rgb, shares):
        name = colour_name(c)
        named[name] = named.get(name, 0.0) + float(s)
    gray = cv2.cvtColor(rgb_u8, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    hsv = cv2.cvtColor(rgb_u8, cv2.COLOR_RGB2HSV)
    return RegionStats(
        colours=sorted(named.items(), key=lambda kv: -kv[1]),
        texture=float(np.sqrt(gx**2 + gy**2).mean() / 4.0),
        brightness=float(gray.mean() / 255.0),
        saturation=float(hsv[..., 1].mean() / 255.0),
    )


def material_guess(colour: str, texture: float, outdoor: bool) -> str:
    """A plausible material word for a region of this colour and texture."""
    woody = {"brown", "dark brown", "tan", "beige"}
    greens = {"green", "dark green", "olive"}
    neutral = {"white", "cream", "light grey", "grey", "dark grey", "black", "beige"}
    if colour in greens:
        return "foliage" if texture > 6 else "painted surfaces" if not outdoor else "grass"
    if colour in ("sky blue", "blue") and outdoor and texture < 4:
        return "open sky"
    if colour in woody:
        return "wood" if texture > 4 else "plaster" if colour in ("beige", "tan") else "wooden furniture"
    if colour in ("terracotta", "red") and texture > 5:
        return "brick"
    if colour in neutral:
        if texture > 9:
            return "stone" if outdoor else "fabric and clutter"
        return "concrete" if outdoor and colour in ("grey", "dark grey") else "painted walls"
    return "painted surfaces" if texture < 6 else "textured surfaces"


def _sky_fraction(rgb_u8: np.ndarray) -> float:
    top = rgb_u8[: max(1, rgb_u8.shape[0] // 4)]
    hsv = cv2.cvtColor(top, cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(np.float32)
    gray = cv2.cvtColor(top, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grad = np.abs(cv2.Laplacian(gray, cv2.CV_32F)).reshape(-1)
    blue = (hsv[:, 0] > 90) & (hsv[:, 0] < 130) & (hsv[:, 1] > 40) & (hsv[:, 2] > 120)
    overcast = (hsv[:, 1] < 30) & (hsv[:, 2] > 200)
    return float(((blue | overcast) & (grad < 6)).mean())


def is_outdoor(rgb_u8: np.ndarray) -> bool:
    stats = region_stats(rgb_u8)
    green = sum(s for c, s in stats.colours if c in ("green", "dark green", "olive"))
    return _sky_fraction(rgb_u8) > 0.25 or green > 0.35


def _list(words: list[str]) -> str:
    words = list(dict.fromkeys(words))
    if len(words) <= 1:
        return "".join(words)
    return ", ".join(words[:-1]) + " and " + words[-1]


def _edge_phrase(rgb_u8: np.ndarray, outdoor: bool) -> str:
    st = region_stats(rgb_u8, k=2)
    colour = st.colours[0][0]
    return f"{colour} {material_guess(colour, st.texture, outdoor)}"


class ClassicalPromptWriter(PromptWriter):
    def describe(self, image_a: torch.Tensor, image_b: torch.Tensor) -> str:
        a, b = to_uint8(image_a), to_uint8(image_b)
        outdoor = is_outdoor(a) or is_outdoor(b)
        both = np.concatenate([cv2.resize(a, (256, 192)), cv2.resize(b, (256, 192))], axis=1)
        st = region_stats(both, k=5)
        bright = "brightly lit" if st.brightness > 0.62 else "dimly lit" if st.brightness < 0.3 else "evenly lit"
        top_colours = [c for c, s in st.colours if s > 0.12][:3] or [st.colours[0][0]]
        materials = [material_guess(c, st.texture, outdoor) for c in top_colours]
        setting = "An outdoor scene" if outdoor else "An indoor room"
        strip = lambda img, side: img[:, : max(2, img.shape[1] // 8)] if side == "left" else img[:, -max(2, img.shape[1] // 8):]  # noqa: E731
        a_right, b_left = _edge_phrase(strip(a, "right"), outdoor), _edge_phrase(strip(b, "left"), outdoor)
        a_left, b_right = _edge_phrase(strip(a, "left"), outdoor), _edge_phrase(strip(b, "right"), outdoor)
        return (
            f"{setting}, {bright}, mostly {_list(top_colours)} with {_list(materials)}. "
            f"The unseen space between the two photos continues from {a_right} at the right edge of the first "
            f"to {b_left} at the left edge of the second (or from {b_right} to {a_left}), "
            f"in the same style, seamless, photorealistic."
        )
