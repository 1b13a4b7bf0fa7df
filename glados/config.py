"""Configuration: dataclasses, the ``cpu`` and ``paper`` presets, TOML and overrides.

``load_config("cpu", toml_path, ["expand.fit_steps=64"], ["depth=onnx:/m.onnx"])``
builds a :class:`Config`; ``Config.to_dict()`` is what a session records.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .optim import FitConfig

__all__ = [
    "Config", "VLMConfig", "InputConfig", "BridgeConfig", "CoarseConfig", "ExpandConfig", "MCSConfig", "RefineConfig",
    "PRESETS", "PRIOR_ROLES", "load_config", "preset", "ConfigError",
]

PRIOR_ROLES = (
    "prompt", "anchor", "judge", "pointmap", "depth", "inpaint", "denoiser", "grid_inpaint", "upscale",
)


class ConfigError(ValueError):
    pass


@dataclass
class InputConfig:
    working_long_side: int = 512    # working copies: long side (the bridge stage works at this size)
    scene_long_side: int = 512      # the 3D scene is fitted to views of this long side
    max_pixels: int = 100_000_000   # refuse larger images (decompression bombs)
    min_side: int = 32              # refuse smaller images
    focal_guess: float = 0.9        # focal length / long side when intrinsics are unknown


@dataclass
class BridgeConfig:
    m: int = 3                                   # candidate anchors
    gap_fractions: tuple[float, ...] = (0.25, 0.4, 0.55)  # gap / the anchor's field of view
    seed: int = 0                                # bumped by "regenerate"


@dataclass
class CoarseConfig:
    align_iters: int = 300
    align_lr: float = 0.01
    align_samples: int = 4096        # pixels per pointmap used by the aligner
    fit_steps: int = 256
    cover_alpha: float = 0.7         # later views add Gaussians only where alpha < this
    min_matches: int = 30            # verified matches a view needs to count as registered
    max_residual: float = 0.05       # aligned pointmap residual (relative to depth) above which it fails
    pair_min_matches: int = 80       # verified matches a pair needs to count (classical pointmaps)


@dataclass
class ExpandConfig:
    n_poses: int = 200               # trajectory poses searched for holes
    probe_scale: float = 0.25        # hole search renders at this fraction of the scene size
    erode: bool = True               # clean hole masks by one 5x5 erosion (else: drop specks only)
    hole_alpha: float = 0.7
    skip_ratio: float = 0.6          # poses with more holes than this are skipped
    stop_ratio: float = 0.03         # stop when the best pose has fewer holes than this
    max_views: int = 20
    neighbour_skip: int = 2          # poses within this many of a chosen one are skipped
    fit_steps: int = 256
    depth_edge: float = 0.08         # 5x5 depth range / scene depth range that marks an edge
    propagate_iters: int = 100       # residual propagation into the hole (box blur 15x15)


@dataclass
class MCSConfig:
    n_views: int = 8
    resolution: int = 512
    schedule_steps: int = 50         # LCM schedule length
    start_step: int = 10             # T: noise to step T of the schedule
    fit_steps: int = 256             # fusion steps per denoising step
    blend: float = 0.7               # w: weight of the rectified noise
    gt_weight: float | None = None   # ground-truth frames weighted x this (None: x n_views)
    restart: bool = False            # each step restarts from the pre-MCS scene
    # The photos are a hard constraint: a Gaussian whose blending weights in a photo sum to
    # more than this many pixels (before or after a fusion fit) keeps its pre-MCS parameters.
    # None turns the guard off (the paper's plain fusion, which moves the photos' edges).
    photo_guard: float | None = 0.05
    enabled: bool = True


@dataclass
class RefineConfig:
    cycles: int = 5
    noise_start: float = 0.20
    noise_end: float = 0.0005
    hole_alpha: float = 0.5          # holes: alpha below this
    n_views: int = 8                 # trajectory views rendered per cycle
    fit_steps: int = 300
    upscale: int = 2
    passes: int = 4                  # K noise-averaging passes per step (diffusion grid inpainter)


@dataclass
class VLMConfig:
    """An OpenAI-compatible chat-completions endpoint (Gemini, vLLM, Ollama, LM Studio)."""

    base_url: str = "http://127.0.0.1:8000/v1"
    model: str = ""
    api_key_env: str = "GLADOS_VLM_API_KEY"   # name of the environment variable holding the key
    timeout_s: float = 120.0
    retries: int = 2
    temperature: float = 0.2
    max_tokens: int = 300


@dataclass
class Config:
    preset: str = "cpu"
    seed: int = 0
    render_backend: str | None = None
    inputs: InputConfig = field(default_factory=InputConfig)
    bridge: BridgeConfig = field(default_factory=BridgeConfig)
    coarse: CoarseConfig = field(default_factory=CoarseConfig)
    expand: ExpandConfig = field(default_factory=ExpandConfig)
    mcs: MCSConfig = field(default_factory=MCSConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    fit: FitConfig = field(default_factory=FitConfig)
    vlm: VLMConfig = field(default_factory=VLMConfig)
    priors: dict[str, str] = field(default_factory=lambda: {r: "classical" for r in PRIOR_ROLES})
    prior_options: dict[str, dict] = field(default_factory=dict)  # per role, adapter-specific settings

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


def _cpu() -> Config:
    """Sized to finish on a 2-core CPU in minutes."""
    cfg = Config(preset="cpu")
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
    cfg.refine.cycles = 3
    cfg.refine.fit_steps = 40
    cfg.refine.n_views = 6
    return cfg


def _test() -> Config:
    """Tiny: for tests of the whole pipeline on small images."""
    cfg = _cpu()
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


PRESETS = {"cpu": _cpu, "paper": _paper, "test": _test}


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


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _parse_value(text: str) -> Any:
    """A --set value: TOML syntax when it parses (numbers, booleans, arrays), else a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def load_config(
    preset_name: str = "cpu",
    toml_path: str | Path | None = None,
    overrides: list[str] | None = None,
    priors: list[str] | None = None,
) -> Config:
    """Preset, then the TOML file, then ``key=value`` overrides, then ``role=backend[:path]``."""
    data = preset(preset_name).to_dict()
    if toml_path is not None:
        try:
            file_data = tomllib.loads(Path(toml_path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"cannot read config {toml_path}: {exc}") from exc
        file_data.pop("preset", None)
        data = _merge(data, file_data)
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        parts = key.strip().split(".")
        node = data
        for p in parts[:-1]:
            if not isinstance(node.get(p), dict):
                raise ConfigError(f"--set {key}: {p!r} is not a section")
            node = node[p]
        if parts[-1] not in node:
            raise ConfigError(f"--set {key}: unknown setting {parts[-1]!r}")
        node[parts[-1]] = _parse_value(value.strip())
    for item in priors or []:
        if "=" not in item:
            raise ConfigError(f"--prior expects role=backend[:path], got {item!r}")
        role, spec = (s.strip() for s in item.split("=", 1))
        if role not in PRIOR_ROLES:
            raise ConfigError(f"--prior: unknown role {role!r}; roles are {', '.join(PRIOR_ROLES)}")
        data["priors"][role] = spec
    cfg = Config.from_dict(data)
    cfg.preset = preset_name
    for role in cfg.priors:
        if role not in PRIOR_ROLES:
            raise ConfigError(f"priors: unknown role {role!r}; roles are {', '.join(PRIOR_ROLES)}")
    return cfg
