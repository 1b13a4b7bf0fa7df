"""Configuration: the settings as dataclasses, and the ``cpu`` (512 px, the default), ``fast``
(256 px), ``quality`` (1024 px), ``paper`` and ``test`` presets.

``Config.to_dict()`` is what a session records and ``Config.from_dict`` reads it back;
TOML files and ``--set`` overrides are parsed by :mod:`glados.settings.files`.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from typing import Any

from .fit import FitConfig
from .fields import section, setting

__all__ = [
    "Config", "VLMConfig", "InputConfig", "BridgeConfig", "CoarseConfig", "ExpandConfig", "MCSConfig", "RefineConfig",
    "PriorSettings", "AnchorPriorConfig", "PointmapPriorConfig", "GridInpaintPriorConfig",
    "PRESETS", "PRIOR_ROLES", "preset", "ConfigError",
]

PRIOR_ROLES = (
    "prompt", "anchor", "judge", "pointmap", "depth", "inpaint", "denoiser", "grid_inpaint", "upscale",
)


class ConfigError(ValueError):
    pass


@dataclass
class InputConfig:
    working_long_side: int = setting(512, "working copies: long side (the bridge stage works at this size)")
    scene_long_side: int = setting(512, "the 3D scene is fitted to views of this long side")
    max_pixels: int = setting(100_000_000, "refuse larger images (decompression bombs)")
    min_side: int = setting(32, "refuse smaller images")
    focal_guess: float = setting(0.9, "focal length / long side assumed for a photo whose intrinsics are unknown")


@dataclass
class BridgeConfig:
    m: int = setting(3, "anchor candidates generated (M)")
    placed_from_baseline: bool = setting(True, "a link the author placed apart is bridged from the middle of its "
                                               "baseline (false: by a view turned at A's spot, as before)")
    orbit_layouts: bool = setting(False, "with the Manhattan turns, each turn with B walked round what both photos "
                                         "are centred on, its anchor made half-way along that baseline")
    overlap_links: bool = setting(True, "two photos that overlap widely (a trusted pair, overlap_min_inliers of "
                                        "its matches verified) are tied by their own geometry: no anchor for them")
    # tnt_family's pair (36 degrees apart, 28 % verified) lands 11.6 degrees off without its anchor at
    # 256 px; the shared tours' links (61-75 %) land within 1 degree and keep their photos 3-7 dB better
    overlap_min_inliers: float = setting(0.5, "share of a pair's matches that must be verified for overlap_links")


@dataclass
class CoarseConfig:
    align_iters: int = setting(300, "global alignment: iterations")
    align_lr: float = setting(0.01, "global alignment: learning rate")
    align_samples: int = setting(4096, "global alignment: pixels per pointmap")
    fit_steps: int = setting(256, "scaffold fit: steps")
    keep_depth: float = setting(
        0.03, "scaffold fit: each photo splat's depth stays within this fraction of where it was made, a pixel "
              "of its ray, twice its size (stages/keep_geometry); 0: free")
    min_matches: int = setting(30, "verified matches a view needs to count as registered")
    max_residual: float = setting(0.05, "aligned pointmap residual (relative to depth) above which a view fails")
    # a photo's splats overlap their neighbours less: the fit starts nearer the photo
    photo_splat_size: float = setting(1.0, "a photo's splats start this many times the one-pixel size")
    photo_splat_opacity: float = setting(0.8, "a photo's splats start with this opacity")


@dataclass
class ExpandConfig:
    n_poses: int = setting(200, "path poses searched for holes")
    probe_scale: float = setting(0.25, "the hole search renders at this fraction of the scene size")
    erode: bool = setting(True, "clean hole masks by one 5x5 erosion (else: drop specks only)")
    skip_ratio: float = setting(0.6, "poses with more holes than this share are skipped (nothing to anchor a fill)")
    stop_ratio: float = setting(0.03, "stop when the worst pose has fewer holes than this share")
    max_views: int = setting(20, "expansion views at most")
    neighbour_skip: int = setting(2, "poses within this many of a chosen one are skipped")
    fit_steps: int = setting(256, "fit steps per expansion view")
    local_fit: bool = setting(True, "fit each view's new splats alone, in the crop they fill (else every "
                                    "expansion splat over every frame, at full size)")
    depth_edge: float = setting(0.08, "5x5 depth range / scene depth range that marks a depth edge")
    propagate_iters: int = setting(100, "depth residual propagation into the hole (box blur 15x15)")
    photo_growth: float = setting(1.0, "the hole search draws the photos' splats this many times their size")


@dataclass
class MCSConfig:
    n_views: int = setting(8, "path views denoised together")
    resolution: int = setting(512, "long side of the views MCS denoises")
    schedule_steps: int = setting(50, "LCM schedule length")
    start_step: int = setting(10, "T: noise to step T of the schedule")
    fit_steps: int = setting(256, "fusion steps per denoising step")
    blend: float = setting(0.7, "w: weight of the rectified noise")
    gt_weight: float | None = setting(None, "photo frames weighted x this (none: x n_views)")
    restart: bool = setting(False, "each step restarts from the pre-MCS scene")
    # The photos are a hard constraint; None turns the guard off (the paper's plain
    # fusion, which moves the photos' edges).
    photo_guard: float | None = setting(
        0.05, "a Gaussian whose blending weights in a photo sum to more pixels than this keeps its pre-MCS values")
    enabled: bool = setting(True, "run multi-view consistency sampling at all")
    min_free_share: float = setting(
        0.0, "MCS runs only when the splats it may move (no photo shows them) draw at least this share of its "
              "views' pixels (0: always)")


@dataclass
class RefineConfig:
    cycles: int = setting(5, "refinement cycles at most")
    noise_start: float = setting(0.20, "grid inpainting noise of the first cycle")
    noise_end: float = setting(0.0005, "grid inpainting noise of the last cycle (and of user masks)")
    hole_alpha: float = setting(0.5, "refinement fills pixels whose alpha is below this (the benchmark's holes)")
    n_views: int = setting(8, "path views rendered per cycle")
    fit_steps: int = setting(300, "fit steps per cycle")
    keep_depth: float = setting(
        0.0, "the photo fit in both conventions keeps each photo splat this near its depth, a pixel of its "
              "ray, twice its size (stages/keep_geometry); 0: free")
    upscale: int = setting(2, "filled views are super-resolved by this factor before lifting")
    stop_ratio: float = setting(0.0, "no more cycles once the path's holes are at most this share "
                                     "(0: only when none are left)")
    min_gain: float = setting(0.0, "no more cycles once the last one took the path's holes down by less "
                                   "than this share of them (0: no such stop)")
    both_conventions_steps: int = setting(0, "most steps of the photos' last fit (before the hole cycles, which "
                                             "leave the photos' splats alone) in the classic and the "
                                             "antialiased convention at once, so viewers of either draw them "
                                             "alike; it stops once they agree (0: none)")
    both_conventions_agreement: float = setting(0.0, "weight of the two conventions' difference in that fit, "
                                                     "beside each one's difference from the photo: it buys "
                                                     "agreement with fidelity (0: the photo terms alone)")
    both_conventions_coverage: float = setting(0.0, "weight of the path views' coverage in that fit: each step "
                                                    "one of the hole cycles' views, at half size, asks to stay "
                                                    "opaque, so the photos' splats close the cracks between "
                                                    "them (0: the photo terms alone)")


@dataclass
class VLMConfig:
    """An OpenAI-compatible chat-completions endpoint (Gemini, vLLM, Ollama, LM Studio)."""

    base_url: str = setting("http://127.0.0.1:8000/v1", "chat-completions endpoint of the VLM prompt writer/judge")
    model: str = setting("", "model name sent to the endpoint")
    api_key_env: str = setting("GLADOS_VLM_API_KEY", "environment variable holding the API key")
    timeout_s: float = setting(120.0, "seconds per request")
    retries: int = setting(2, "retries of a failed request")
    temperature: float = setting(0.2, "sampling temperature")
    max_tokens: int = setting(300, "longest answer")


@dataclass
class AnchorPriorConfig:
    gap_fractions: tuple[float, ...] = setting(
        (0.25, 0.4, 0.55), "field-of-view layouts: the gap between A and B / the anchor's field of view")


@dataclass
class PointmapPriorConfig:
    pair_min_matches: int = setting(80, "verified matches a photo pair needs to be related by its own geometry")
    affine_features: bool = setting(
        True, "also match affine-simulated SIFT (ASIFT) when plain SIFT finds few matches: wide-baseline pairs "
              "register, at several seconds a pair")
    vanishing_points: bool = setting(
        True, "check a photo pair's rotation against the photos' vanishing points (taking theirs where the "
              "essential matrix is degenerate) and find an unknown focal where the two agree")
    dense_stereo: bool = setting(
        True, "photos that overlap with a baseline get their depth from PatchMatch stereo between them (one "
              "surface both agree on), the monocular prior only where stereo is unconfident; off: the "
              "triangulated matches densified over the prior")
    one_surface: bool = setting(
        False, "with dense_stereo: where stereo leaves the later photo of a pair unmeasured, it takes the "
              "earlier one's surface where that is not behind its own guess (one depth for what both see)")


@dataclass
class GridInpaintPriorConfig:
    passes: int = setting(4, "K noise-averaging passes per denoising step (diffusion grid inpainter)")


@dataclass
class PriorSettings:
    """Settings of the priors, one section per role that has any."""

    anchor: AnchorPriorConfig = section(AnchorPriorConfig, "the anchor generator")
    pointmap: PointmapPriorConfig = section(PointmapPriorConfig, "the pointmap prior")
    grid_inpaint: GridInpaintPriorConfig = section(GridInpaintPriorConfig, "the grid inpainter")
    vlm: VLMConfig = section(VLMConfig, "the VLM behind the vlm prompt writer and judge")


@dataclass
class Config:
    preset: str = setting("cpu", "the preset these settings started from")
    seed: int = setting(0, "session seed (every stage's seed derives from it)")
    render_backend: str | None = setting(None, "cpu, reference or gsplat (none: gsplat with CUDA, else cpu)")
    cover_alpha: float = setting(0.7, "a pixel the scene covers has at least this alpha (holes are below it)")
    photo_guard: float | None = setting(
        0.25, "after every stage and at export, a splat not of a photo whose blending weights in view A or B "
              "sum to more than this many pixels is removed (none: off)")
    inputs: InputConfig = section(InputConfig, "the photos")
    bridge: BridgeConfig = section(BridgeConfig, "stage 1, generative bridging")
    coarse: CoarseConfig = section(CoarseConfig, "stage 2, coarse reconstruction")
    expand: ExpandConfig = section(ExpandConfig, "stage 3a, context expansion")
    mcs: MCSConfig = section(MCSConfig, "stage 3b, multi-view consistency sampling")
    refine: RefineConfig = section(RefineConfig, "stage 4, refinement")
    fit: FitConfig = section(FitConfig, "fitting Gaussians to frames (every stage)")
    prior_settings: PriorSettings = section(PriorSettings, "the priors")
    priors: dict[str, str] = section(lambda: {r: "classical" for r in PRIOR_ROLES},
                                     "backend per role: classical or backend:location")
    prior_options: dict[str, dict] = section(dict, "per role, adapter-specific options (steps, guidance, ...)")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any], strict: bool = True) -> "Config":
        """``strict=False`` drops settings this version does not know (a session
        written by an older or newer GLADOS still opens)."""
        return _build(Config, d, "config", strict)

    def fit_config(self, steps: int, **changes: Any) -> FitConfig:
        """The fitting settings with a stage's step count (and any other change)."""
        return dataclasses.replace(self.fit, steps=steps, backend=self.render_backend, **changes)


def _paper() -> Config:
    return Config(preset="paper")  # the dataclass defaults are the paper's numbers


def _fast() -> Config:
    """256-px scenes on a 2-core CPU in about three minutes (the booth)."""
    cfg = Config(preset="fast")
    cfg.inputs.scene_long_side = 256
    # fewer, bolder steps than the paper's schedule (INRIA's colour rate, 10x its means rate)
    cfg.fit.lr_means = 1e-3
    cfg.fit.lr_colour = 1e-2
    cfg.fit.lr_scales = 2e-2
    cfg.coarse.fit_steps = 150
    cfg.coarse.align_iters = 150
    cfg.coarse.align_samples = 2048
    cfg.expand.fit_steps = 40
    cfg.expand.max_views = 8
    cfg.expand.depth_edge = 0.15  # small holes at 256 px: keep more of each fill
    cfg.expand.n_poses = 60
    cfg.expand.probe_scale = 1.0   # thin holes vanish in smaller renders
    cfg.expand.erode = False       # at 256 px the leftover holes are thin strips
    cfg.expand.stop_ratio = 0.0005  # keep going until the path is nearly hole-free
    cfg.mcs.n_views = 8
    cfg.mcs.resolution = 256
    cfg.mcs.start_step = 4
    cfg.mcs.fit_steps = 32
    cfg.mcs.gt_weight = 1.0  # the observed splats are frozen: the photos only guard their own pixels
    # what MCS may move drew 0.6 % of the bundled three-photo tour's MCS views (overlapping photos,
    # no anchor; the stage took 24 s) and 38.7 % of the bundled pair's (its anchor)
    cfg.mcs.min_free_share = 0.02
    cfg.refine.cycles = 3
    # the three-photo tours' third cycle took the path's holes 0.203 -> 0.195 % (tum_office_desk)
    # and 0.222 -> 0.226 % (strecha_fountain), each after a second that halved them
    cfg.refine.min_gain = 0.25
    cfg.refine.fit_steps = 40
    cfg.refine.n_views = 6
    return cfg


def _cpu() -> Config:
    """512-px scenes on a 2-core CPU in at most four minutes: the fast preset's schedule,
    each fit step on a 256-px crop of its frame."""
    cfg = _fast()
    cfg.preset = "cpu"
    cfg.inputs.scene_long_side = 512
    cfg.fit.crop = 256
    # measured on the bundled pair, 150 crop steps: view A 33.5 -> 35.7 dB, B 36.9 -> 40.0 dB
    cfg.coarse.photo_splat_size = 0.5
    cfg.coarse.photo_splat_opacity = 0.95
    cfg.expand.probe_scale = 0.5   # 256-px probes, as the fast preset's
    cfg.expand.max_views = 6       # the bundled pair: views 7 and 8 took the path's holes 0.05 % -> 0.03 %
    # The photos' splats start on their pixels and the last photo fit sharpens them again: on
    # the bundled pair (stages re-run on one session), 100 scaffold steps and MCS steps of 16
    # (from 150 and 24) took coarse to 62.5 s and MCS to 37.0 (from about 72 and 45), the photos
    # 39.18 / 38.80 -> 38.87 / 38.70 dB, the path's holes 0.010 -> 0.009 %
    cfg.coarse.fit_steps = 100
    cfg.mcs.start_step = 3         # three denoising steps of 16 fit steps (the fast preset: 4 of 32)
    cfg.mcs.fit_steps = 16
    cfg.refine.upscale = 1         # the views are already at the scene's size
    cfg.refine.stop_ratio = 0.0005  # as expansion: 0.05 % of the path, pinholes no viewer shows
    # Spark's default convention draws the photos as ours does: the bundled pair's view A 16.8 ->
    # 37.9 dB in 20 steps (49 s); the shared kitchen needs 40 (12.4 -> 36.7 dB); tnt_family's
    # three-photo tour, its photos overlapping, 34.4 dB at its worst photo after 50, 36.4 after 70;
    # tnt_family's pair, apart after 70 (33.82 / 36.01 dB), agreed after 100 (36.08 / 37.73 dB)
    cfg.refine.both_conventions_steps = 120
    # that fit grows the photos' splats, which closes the cracks between them along the path: the
    # hole search draws them grown (the bundled three-photo tour, as the photos' splats are: the path
    # 3.65 % holes, grown twice: 1.77 %; the bundled pair 0.79 -> 0.68 %)
    cfg.expand.photo_growth = 2.0
    # the cracks that fit leaves (the bundled tour, the scene of that expansion: 0.119 % of the cycles'
    # views; strecha_fountain's tour 0.176 %) it closes when the path asks to stay covered: weight 1:
    # 0.070 % on strecha_fountain's; 3: 0.041 and 0.045 %, under the cycles' stop; 10: 0.033 %, its
    # photos 0.1-0.2 dB down. Each costs a 256-px render a step (the bundled pair's fit +2.0 s)
    cfg.refine.both_conventions_coverage = 3.0
    return cfg


def _quality() -> Config:
    """1024-px scenes: the cpu preset's schedule on frames of four times the pixels."""
    cfg = _cpu()
    cfg.preset = "quality"
    cfg.inputs.working_long_side = 1024
    cfg.inputs.scene_long_side = 1024
    cfg.fit.crop = 512
    cfg.expand.probe_scale = 0.25
    cfg.mcs.resolution = 512
    return cfg


def _test() -> Config:
    """Tiny: for tests of the whole pipeline on small images."""
    cfg = _fast()
    cfg.preset = "test"
    cfg.inputs.working_long_side = 128
    cfg.inputs.scene_long_side = 64
    cfg.inputs.min_side = 16
    cfg.coarse.fit_steps = 20
    cfg.coarse.align_iters = 60
    cfg.expand.fit_steps = 8
    cfg.expand.max_views = 2
    cfg.expand.n_poses = 24
    cfg.mcs.n_views = 2
    cfg.mcs.resolution = 64
    cfg.mcs.start_step = 2
    cfg.mcs.fit_steps = 4
    cfg.refine.cycles = 1
    cfg.refine.fit_steps = 8
    cfg.refine.n_views = 2
    return cfg


PRESETS = {"cpu": _cpu, "fast": _fast, "quality": _quality, "paper": _paper, "test": _test}


def preset(name: str) -> Config:
    try:
        return PRESETS[name]()
    except KeyError:
        raise ConfigError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}") from None


def _coerce(tp: Any, value: Any, where: str, strict: bool = True) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return _build(tp, value, where, strict)
    if origin is typing.Union or str(origin) == "types.UnionType":
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(inner[0], value, where)
    if origin is tuple:
        if isinstance(value, str):
            value = [v for v in value.split(",") if v.strip()]
        return tuple(_coerce(args[0], v, where) for v in value)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        if args and args[1] is dict:
            return {str(k): dict(v) for k, v in value.items()}
        return {str(k): str(v) for k, v in value.items()}
    if tp is bool:
        if isinstance(value, str):
            if value.lower() in ("1", "true", "yes", "on"):
                return True
            if value.lower() in ("0", "false", "no", "off"):
                return False
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return bool(value)
    if tp in (int, float, str):
        try:
            out = tp(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected {tp.__name__}, got {value!r}") from None
        if tp is int and isinstance(value, float) and value != int(value):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return out
    return value


def _build(cls: type, data: dict[str, Any], where: str, strict: bool = True) -> Any:
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - known
    if unknown and strict:
        raise ConfigError(f"{where}: unknown setting(s) {sorted(unknown)}; known: {sorted(known)}")
    base = cls()
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            kwargs[f.name] = _coerce(hints[f.name], data[f.name], f"{where}.{f.name}", strict)
        else:
            kwargs[f.name] = getattr(base, f.name)
    return cls(**kwargs)
