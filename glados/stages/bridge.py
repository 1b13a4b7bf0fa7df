"""Stage 1 — generative spatial bridging.

For each link of the tour (two consecutive photos): a prompt for the space between them
(or the user's edited one), M candidate anchors that overlap both, and the judge's scores;
the best candidate is the link's default anchor, which the user may override (recorded as
a session choice per link).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from ..settings.config import Config
from ..events import Emitter
from ..geometry.bridge_layout import manhattan_layouts, placed_layout
from ..geometry.panorama import default_K
from ..geometry.matching import verified_matches
from ..io.pixels import to_uint8
from .contract import StageSpec
from ..state import Link, SceneState


def _placed_layouts(view_a, view_b, K_a, K_b, b_in_a: np.ndarray, cfg: Config, metric: bool = False):
    """M candidates of the author's placement (each inpainted with its own draw), or none
    when no anchor can overlap both photos there."""
    sizes = [(v.shape[1], v.shape[0]) for v in (view_a, view_b)]
    Ks = [np.asarray(K, float) if K is not None else default_K(*size, cfg.inputs.focal_guess)
          for K, size in zip((K_a, K_b), sizes)]
    layout = placed_layout(b_in_a, Ks[0], Ks[1], *sizes, metric=metric, from_baseline=cfg.bridge.placed_from_baseline)
    report = {"placement": "the author's", "anchor": layout is not None}
    if layout is None:
        report["reason"] = "B faces nearly away from A where it was placed: no anchor view overlaps both"
    return ([layout] * cfg.bridge.m if layout is not None else []), report


def bridge_link(view_a, view_b, K_a, K_b, request: Link, priors, cfg: Config, emit: Emitter,
                b_in_a: np.ndarray | None = None, metric: bool = False) -> tuple[Link, dict]:
    """One link's bridge: its prompt, M candidates (one per layout hypothesis when both photos
    show a Manhattan frame; all of the author's placement ``b_in_a``, B's world-to-camera in
    A's frame, when given; ``metric`` when its units are metres) and the judge's pick, drawn
    from ``request.seed``."""
    seed = request.seed
    torch.manual_seed(seed)  # each link draws from its own seed, whatever ran before it
    np.random.seed(seed % (2**32))
    timings = {}
    total = cfg.bridge.m + 2
    t = time.perf_counter()
    if request.prompt:
        prompt, source = request.prompt, "user"
    else:
        emit.progress(0, total, "writing the prompt")
        prompt, source = priors.prompt.describe(view_a, view_b), "prompt writer"
    timings["prompt_s"] = round(time.perf_counter() - t, 3)
    emit.message(f"prompt ({source}): {prompt}")

    t = time.perf_counter()
    if b_in_a is not None:
        layouts, frame_report = _placed_layouts(view_a, view_b, K_a, K_b, b_in_a, cfg, metric)
    else:
        layouts, frame_report = manhattan_layouts(to_uint8(view_a), to_uint8(view_b), K_a, K_b, seed=seed,
                                                  orbits=cfg.bridge.orbit_layouts)
    timings["layouts_s"] = round(time.perf_counter() - t, 3)
    if b_in_a is not None:
        emit.message("B where the author placed it" + ("" if layouts else f": {frame_report['reason']}"))
    elif layouts:
        emit.message(f"Manhattan frame in both photos: {len(layouts)} layouts of B")
    else:
        emit.message(f"{frame_report.get('reason', 'no frame')}: field-of-view layouts")
    emit.progress(1, total, f"generating {len(layouts) or cfg.bridge.m} candidates")
    t = time.perf_counter()
    made = priors.anchor.generate(view_a, view_b, prompt, cfg.bridge.m, seed, K_a=K_a, K_b=K_b,
                                  layouts=layouts or None)
    if not made:
        raise RuntimeError("the anchor generator returned no candidates")
    candidates = [c.image for c in made]
    timings["generate_s"] = round(time.perf_counter() - t, 3)
    for i, c in enumerate(candidates):
        emit.preview_image(to_uint8(c), f"candidate {i}")

    emit.progress(1 + cfg.bridge.m, total, "scoring the candidates")
    t = time.perf_counter()
    cards = priors.judge.score(view_a, view_b, candidates, [c.layout for c in made])
    timings["judge_s"] = round(time.perf_counter() - t, 3)
    scores = [c.to_dict() for c in cards]
    best = int(np.argmax([c.total for c in cards]))
    emit.progress(total, total, f"judge picks candidate {best} ({cards[best].total:.2f})")
    report = {
        "prompt_source": source,
        "judge_pick": best,
        "layouts": [c.layout for c in made],
        "frames": frame_report,
        "timings": timings,
        "seed": seed,
    }
    link = Link(prompt=prompt, candidates=candidates, scores=scores, anchor_index=best,
                layouts=[c.layout for c in made], seed=seed)
    return link, report


def overlap_of(view_a, view_b, min_matches: int, min_inliers: float, matcher=None, confirmed=None) -> dict | None:
    """The two photos' verified matches when they overlap widely (at least ``min_matches``
    verified, and ``min_inliers`` of all matches or a rotation the photos' vanishing points
    confirm), else None: a weaker pair places them less surely than an anchor's views do.
    ``matcher(a, b) -> (pts_a, pts_b, info)``: the pointmap prior's own matching when it has
    one (the classical prior's: plain SIFT, then affine SIFT for wide angles; its features
    and matches are then the coarse stage's too), else plain SIFT here. ``confirmed(a, b) ->
    bool``: the prior's check of the pair's rotation against the vanishing points (indoor
    pairs matched on one plane verify a small share of their matches: 25-31 % on the
    bundled tour, placed within 0.5 degrees once the frames give the rotation)."""
    a, b = to_uint8(view_a), to_uint8(view_b)
    if matcher is not None:
        _, _, info = matcher(a, b)
        n, ratio, raw = int(info["verified"]), float(info["inlier_ratio"]), int(info["raw_matches"])
    else:
        m = verified_matches(a, b, mutual=True)  # as the classical prior's first try
        n, raw = m.n_inliers, len(m.pts_a)
        ratio = n / max(raw, 1)
    if n < min_matches:
        return None
    out = {"verified": n, "inlier_ratio": round(ratio, 3), "matches": raw}
    if ratio >= min_inliers:
        return out
    if confirmed is not None and confirmed(a, b):
        return {**out, "confirmed_by": "vanishing points"}
    return None


def _frames_check(pointmap, K_a, K_b):
    """The pointmap prior's check of a pair's rotation against its photos' vanishing points,
    with the link's intrinsics, where the prior has one."""
    check = getattr(pointmap, "confirmed_by_frames", None)
    return None if check is None else (lambda a, b: check(a, b, K_a, K_b))


def run(state: SceneState, priors, cfg: Config, emit: Emitter) -> SceneState:
    requests = state.links or [Link(seed=state.seed + l) for l in range(state.n_links)]
    links, reports = [], []
    for l, request in enumerate(requests):
        view_a, view_b = state.link_photos(l)
        K_a, K_b = state.link_Ks(l)
        sub = emit.sub(100 * l, 100, 100 * len(requests)) if len(requests) > 1 else emit
        overlap = overlap_of(view_a, view_b, cfg.prior_settings.pointmap.pair_min_matches,
                             cfg.bridge.overlap_min_inliers, getattr(priors.pointmap, "matches", None),
                             _frames_check(priors.pointmap, K_a, K_b)) \
            if cfg.bridge.overlap_links else None
        if overlap is not None:  # an anchor would only repeat what the photos show, less exactly
            sub.message(f"photos {l + 1} and {l + 2} overlap ({overlap.get('verified')} verified matches, "
                        f"{100 * overlap.get('inlier_ratio', 0):.0f} %): linked by their own geometry, no anchor")
            links.append(Link(prompt=request.prompt, candidates=[], scores=[], anchor_index=None, layouts=[],
                              seed=request.seed, overlap=overlap))
            reports.append({"overlap": overlap, "seed": request.seed})
            continue
        placed = state.placement.relative(l, l + 1) if state.placement is not None else None
        link, report = bridge_link(view_a, view_b, K_a, K_b, request, priors, cfg, sub, b_in_a=placed,
                                   metric=bool(state.placement is not None and state.placement.metric))
        links.append(link)
        reports.append(report)
    # link 0's report at the top level, as for a pair; every link's under "links"
    report = {**reports[0], "links": reports} if len(reports) > 1 else reports[0]
    return dataclasses.replace(state, links=links, reports={**state.reports, "bridge": report})


SPEC = StageSpec(
    name="bridge",
    title="Generative spatial bridging",
    run=run,
    outputs=("links", "reports"),
)
