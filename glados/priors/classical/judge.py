"""Scores how well a candidate bridges the two views, from image evidence only.

Terms, each in [0, 1]:
- support: geometrically verified matches with each view (SIFT + MAGSAC); the smaller
  of the two counts counts, because an anchor must bridge *both* views;
- consistency: where the homography fitted to a view's matches lays that view over
  the candidate, the candidate shows that view's pixels (a candidate whose parts are in
  the wrong places shows other content there);
- seam: no hard vertical cut through the image (a column whose colour jump is far
  above the image's usual one, as where two unrelated images are butted together);
- colour: the candidate's colours are the inputs' colours (Lab histogram overlap);
- texture: no region far busier than anything in the inputs (noise, garbage fills).
With the candidate's layout (where it places B, see ``layout_cues``), two more:
- overlap: where the layout makes A and B see the same directions, they agree;
- join: where A and B touch with no gap, the image continues across the join;
- facing: walls the layout makes face the same way in A and B look alike;
and consistency is measured on the exact footprints the layout gives.
The total is their weighted geometric mean, so one failing term sinks a candidate.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ...geometry.matching import Features, match, same_draws, sift, verify
from ...io.pixels import to_uint8
from ..base import AnchorJudge, ScoreCard
from .layout_cues import (agreement, facing_distance, facing_term, join_roughness, join_term, lay_photos,
                          overlap_agreement)

WEIGHTS = {"support": 0.3, "consistency": 0.25, "seam": 0.2, "colour": 0.1, "texture": 0.15, "overlap": 0.3,
           "join": 0.3, "facing": 0.3}
SUPPORT_SCALE = 15.0      # matches at which support reaches 1 - 1/e: registration needs ~30 (0.86)
SEAM_FREE_RATIO = 5.0     # column-jump ratios up to this are normal photo structure
SEAM_SCALE = 4.0
BUSY_SCALE = 0.05         # fraction of over-busy blocks at which texture falls to 1/e
AGREE_LAB = 14.0          # Lab distance (8-bit units) below which a warped pixel agrees


def _lab(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_RGB2LAB).astype(np.float32)


def seam_ratio(img: np.ndarray) -> float:
    """Largest column-to-column colour jump (median over rows) over the typical one."""
    dx = np.abs(np.diff(_lab(img), axis=1)).sum(-1)
    per_col = np.median(dx, axis=0)
    return float(per_col.max() / (np.median(per_col) + 1.0))


def colour_overlap(img: np.ndarray, refs: list[np.ndarray], bins: int = 16) -> float:
    def hist(x: np.ndarray) -> np.ndarray:
        h = cv2.calcHist([cv2.cvtColor(x, cv2.COLOR_RGB2LAB)], [0, 1, 2], None, [bins] * 3, [0, 256] * 3).ravel()
        return h / max(h.sum(), 1.0)

    ref = sum(hist(r) for r in refs) / len(refs)
    return float(np.minimum(hist(img), ref).sum())


def block_energy(img: np.ndarray, block: int = 16) -> np.ndarray:
    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
    lap = np.abs(cv2.Laplacian(g, cv2.CV_32F))
    H, W = (g.shape[0] // block) * block, (g.shape[1] // block) * block
    return lap[:H, :W].reshape(H // block, block, W // block, block).mean((1, 3)).ravel()


def footprint_agreement(cand: np.ndarray, view: np.ndarray, pts_c: np.ndarray, pts_v: np.ndarray) -> tuple[float, float]:
    """(agreement, coverage): the view laid over the candidate by the homography of the
    matches; the fraction of covered pixels whose colour agrees, and the covered share.
    When no homography explains most matches (real parallax) the test does not apply
    and the agreement is 1 (coverage -1 says so)."""
    if len(pts_c) < 8:
        return 0.0, 0.0
    same_draws()
    H, inl = cv2.findHomography(pts_c, pts_v, cv2.USAC_MAGSAC, 3.0)
    if H is None:
        return 0.0, 0.0
    if inl.mean() < 0.6:
        return 1.0, -1.0
    h, w = cand.shape[:2]
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    warped = cv2.warpPerspective(view, H, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT)
    cover = cv2.warpPerspective(np.full(view.shape[:2], 255, np.uint8), H, (w, h), flags=flags) > 250
    cover = cv2.erode(cover.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    if cover.sum() < 0.01 * h * w:
        return 0.0, float(cover.mean())
    blur = lambda x: cv2.GaussianBlur(x, (5, 5), 1.0)  # noqa: E731  (absorbs resampling)
    d = np.linalg.norm(_lab(blur(cand)) - _lab(blur(warped)), axis=-1)
    return float((d[cover] < AGREE_LAB).mean()), float(cover.mean())


class ClassicalJudge(AnchorJudge):
    def score(self, image_a, image_b, candidates, layouts=None) -> list[ScoreCard]:
        a, b = to_uint8(image_a), to_uint8(image_b)
        fa, fb = sift(a), sift(b)
        ref_energy = np.concatenate([block_energy(a), block_energy(b)])
        busy = float(np.percentile(ref_energy, 99)) if ref_energy.size else float("inf")
        layouts = list(layouts) if layouts is not None else [None] * len(candidates)
        walls: dict = {}  # each photo's walls, found once for all candidates
        return [self._score_one(to_uint8(c), a, b, fa, fb, busy, lay, walls) for c, lay in zip(candidates, layouts)]

    @staticmethod
    def _score_one(c: np.ndarray, a: np.ndarray, b: np.ndarray, fa: Features, fb: Features, busy: float,
                   layout: dict | None = None, walls: dict | None = None) -> ScoreCard:
        fc = sift(c)
        ma, mb = verify(*match(fc, fa)), verify(*match(fc, fb))
        na, nb = ma.n_inliers, mb.n_inliers
        agree_a, cover_a = footprint_agreement(c, a, *ma.inlier_points())
        agree_b, cover_b = footprint_agreement(c, b, *mb.inlier_points())
        ratio = seam_ratio(c)
        colour = colour_overlap(c, [a, b])
        energy = block_energy(c)
        texture = float((energy <= busy).mean()) if energy.size else 1.0
        terms = {
            "support": 1.0 - math.exp(-min(na, nb) / SUPPORT_SCALE),
            "consistency": min(1.0, max(0.0, (min(agree_a, agree_b) - 0.4) / 0.4)),
            "seam": math.exp(-max(0.0, ratio - SEAM_FREE_RATIO) / SEAM_SCALE),
            "colour": min(1.0, colour / 0.6),  # photos of one place overlap ~0.6+ in these bins
            "texture": math.exp(-(1.0 - texture) / BUSY_SCALE),
        }
        details = {"matches_a": na, "matches_b": nb, "agreement_a": round(agree_a, 3),
                   "agreement_b": round(agree_b, 3), "coverage_a": round(cover_a, 3), "coverage_b": round(cover_b, 3),
                   "seam_ratio": round(ratio, 2), "colour_overlap": round(colour, 3),
                   "busy_block_fraction": round(1 - texture, 3)}
        laid = lay_photos(a, b, layout, (c.shape[1], c.shape[0]))
        if laid is not None:
            exact = agreement(c, laid)
            share, agree = overlap_agreement(laid)
            rough, seam_px = join_roughness(c, laid)
            terms["consistency"] = min(1.0, max(0.0, (exact - 0.4) / 0.4))
            terms["overlap"] = min(1.0, max(0.0, (agree - 0.3) / 0.4))
            terms["join"] = join_term(rough)
            facing, pairs = facing_distance(a, b, layout, walls)
            terms["facing"] = facing_term(facing)
            details.update({"laid_agreement": round(exact, 3), "overlap_share": round(share, 4),
                            "overlap_agreement": round(agree, 3), "join_roughness": round(rough, 2),
                            "join_px": seam_px, "facing_distance": None if facing is None else round(facing, 1),
                            "facing_pairs": pairs})
        total = math.prod(max(terms[k], 1e-6) ** WEIGHTS[k] for k in terms) ** (1 / sum(WEIGHTS[k] for k in terms))
        return ScoreCard(
            total=float(total),
            terms={k: round(float(v), 4) for k, v in terms.items()},
            details=details,
        )
