"""Builds the priors a config asks for: ``classical`` or an adapter with a local path.

A spec is ``backend`` or ``backend:location`` (``onnx:/models/depth.onnx``,
``diffusers:/models/sd15-inpaint``). Locations are checked when the priors are built,
so a missing model fails at once with the path it wanted; weights load only when a
role is first used, through the shared :class:`~glados.priors.manager.ModelManager`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Generic, TypeVar, cast

from ..settings.config import PRIOR_ROLES, Config
from .base import (AnchorGenerator, AnchorJudge, ConsistencyDenoiser, DepthEstimator, GridInpainter, Inpainter,
                   PointmapModel, PriorError, PromptWriter, Upscaler)
from .manager import MODELS, ModelManager

T = TypeVar("T")

__all__ = ["build_priors", "Priors", "parse_spec", "REGISTRY", "BackendInfo"]


@dataclass(frozen=True)
class BackendInfo:
    """Where a backend's factory lives and what it needs. The factory is called as
    ``factory(location, options, cfg, manager)`` unless ``plain``: then ``factory()``."""

    target: str           # "module:name" of a class or function
    location: str | None  # None (no location), "file", "dir" or "url"
    hint: str = ""        # how to get the model
    plain: bool = False   # built with no arguments (classical backends with nothing to configure)


def _classical(target: str) -> BackendInfo:
    return BackendInfo(target, None, plain=True)


def _configured(target: str) -> BackendInfo:
    """A backend with no model file whose factory reads the config."""
    return BackendInfo(target, None)


REGISTRY: dict[str, dict[str, BackendInfo]] = {
    "prompt": {
        "classical": _classical("glados.priors.classical.prompt:ClassicalPromptWriter"),
        "vlm": _configured("glados.priors.registry:_vlm_prompt"),
    },
    "anchor": {
        "classical": _configured("glados.priors.registry:_classical_anchor"),
        "diffusers": BackendInfo("glados.priors.adapters.diffusers_inpaint:DiffusersAnchorGenerator", "dir",
                                 "a diffusers-format Stable Diffusion inpainting folder (model_index.json inside)"),
    },
    "judge": {
        "classical": _classical("glados.priors.classical.judge:ClassicalJudge"),
        "vlm": _configured("glados.priors.registry:_vlm_judge"),
    },
    "pointmap": {
        "classical": _configured("glados.priors.registry:_classical_pointmaps"),
        "dust3r": BackendInfo("glados.priors.adapters.dust3r:Dust3rPointmaps", "dir",
                              "a clone of naver/dust3r (with croco); set prior_options.pointmap.checkpoint"),
    },
    "depth": {
        "classical": _configured("glados.priors.registry:_classical_depth"),
        "transformers": BackendInfo("glados.priors.adapters.hf_depth:TransformersDepth", "dir",
                                    "a transformers DepthPro or Depth Anything folder (config.json inside)"),
        "onnx": BackendInfo("glados.priors.adapters.onnx_models:OnnxDepth", "file", "an .onnx depth model"),
    },
    "inpaint": {
        "classical": _classical("glados.priors.classical.inpaint:ClassicalInpainter"),
        "diffusers": BackendInfo("glados.priors.adapters.diffusers_inpaint:DiffusersInpainter", "dir",
                                 "a diffusers-format SD/SDXL inpainting folder"),
        "onnx": BackendInfo("glados.priors.adapters.onnx_models:OnnxInpainter", "file", "a LaMa .onnx export"),
    },
    "denoiser": {
        "classical": _classical("glados.priors.classical.denoiser:ClassicalDenoiser"),
        "diffusers": BackendInfo("glados.priors.adapters.lcm:LCMDenoiser", "dir",
                                 "a diffusers SD1.5 folder with an LCM UNet (or set prior_options.denoiser.lora)"),
    },
    "grid_inpaint": {
        "classical": _classical("glados.priors.classical.grid:ClassicalGridInpainter"),
        "diffusers": BackendInfo("glados.priors.adapters.grid_diffusion:DiffusionGridInpainter", "dir",
                                 "a diffusers-format SD1.5 inpainting folder"),
    },
    "upscale": {
        "classical": _classical("glados.priors.classical.upscale:LanczosUpscaler"),
        "spandrel": BackendInfo("glados.priors.adapters.upscalers:SpandrelUpscaler", "file",
                                "a Real-ESRGAN .pth/.safetensors file"),
        "onnx": BackendInfo("glados.priors.adapters.upscalers:OnnxUpscaler", "file", "a super-resolution .onnx model"),
    },
}


def parse_spec(spec: str) -> tuple[str, str | None]:
    spec = spec.strip()
    if ":" in spec:
        backend, location = spec.split(":", 1)
        return backend.strip(), location.strip() or None
    return spec, None


def _check_location(role: str, backend: str, info: BackendInfo, location: str | None) -> None:
    if info.location is None:
        return
    if not location:
        raise PriorError(f"the {role} prior {backend!r} needs a location: {backend}:<{info.location}> ({info.hint})")
    if info.location == "url":
        return
    path = Path(location).expanduser()
    if info.location == "file" and not path.is_file():
        raise PriorError(f"the {role} prior {backend!r} wants the model file {path}, which does not exist "
                         f"({info.hint}); nothing is downloaded: put it there or point --prior {role}=... elsewhere")
    if info.location == "dir" and not path.is_dir():
        raise PriorError(f"the {role} prior {backend!r} wants the model folder {path}, which does not exist "
                         f"({info.hint}); nothing is downloaded: put it there or point --prior {role}=... elsewhere")


def _resolve(target: str) -> Callable[..., Any]:
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)


# --- small factories that need the config -----------------------------------------------------
def _classical_anchor(location, options, cfg: Config, manager, pointmaps=None, depth=None):
    from .classical.anchor import PanoramicBridge

    return PanoramicBridge(gaps=cfg.prior_settings.anchor.gap_fractions, focal_guess=cfg.inputs.focal_guess,
                           min_matches=cfg.prior_settings.pointmap.pair_min_matches,
                           affine_features=cfg.prior_settings.pointmap.affine_features, pointmaps=pointmaps,
                           depth=depth)


def _classical_pointmaps(location, options, cfg: Config, manager):
    from .classical.pointmap import ClassicalPointmaps

    return ClassicalPointmaps(min_matches=cfg.prior_settings.pointmap.pair_min_matches,
                              focal_guess=cfg.inputs.focal_guess,
                              affine_features=cfg.prior_settings.pointmap.affine_features,
                              vanishing_points=cfg.prior_settings.pointmap.vanishing_points,
                              dense_stereo=cfg.prior_settings.pointmap.dense_stereo,
                              one_surface=cfg.prior_settings.pointmap.one_surface)


def _classical_depth(location, options, cfg: Config, manager):
    from .classical.depth import PopupDepth

    return PopupDepth(focal_guess=cfg.inputs.focal_guess)


def _vlm_client(cfg: Config):
    from .vlm import ChatClient

    v = cfg.prior_settings.vlm
    return ChatClient(v.base_url, v.model, api_key_env=v.api_key_env, timeout_s=v.timeout_s, retries=v.retries,
                      temperature=v.temperature, max_tokens=v.max_tokens)


def _vlm_prompt(location, options, cfg, manager):
    from .vlm import VLMPromptWriter

    return VLMPromptWriter(_vlm_client(cfg))


def _vlm_judge(location, options, cfg, manager):
    from .vlm import VLMJudge

    return VLMJudge(_vlm_client(cfg))


class Priors:
    """One backend per role of the paper; each is constructed the first time it is used."""

    def __init__(self, makers: dict[str, Callable[[], Any]], specs: dict[str, str]):
        self._makers = makers
        self._built: dict[str, Any] = {}
        self.specs = specs

    def get(self, role: str) -> Any:
        if role not in self._built:
            if role not in self._makers:
                raise PriorError(f"unknown prior role {role!r}")
            self._built[role] = self._makers[role]()
        return self._built[role]

    prompt: "_Role[PromptWriter]"
    anchor: "_Role[AnchorGenerator]"
    judge: "_Role[AnchorJudge]"
    pointmap: "_Role[PointmapModel]"
    depth: "_Role[DepthEstimator]"
    inpaint: "_Role[Inpainter]"
    denoiser: "_Role[ConsistencyDenoiser]"
    grid_inpaint: "_Role[GridInpainter]"
    upscale: "_Role[Upscaler]"


class _Role(Generic[T]):
    """``priors.depth`` and the like: the role's backend, typed by its interface."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: "Priors | None", objtype: type | None = None) -> T:
        return cast(T, obj.get(self.name)) if obj is not None else cast(T, self)


for _name in PRIOR_ROLES:  # one typed accessor per role of the paper
    _role: _Role = _Role()
    _role.__set_name__(Priors, _name)
    setattr(Priors, _name, _role)


def build_priors(cfg: Config, manager: ModelManager | None = None, overrides: dict[str, Any] | None = None) -> Priors:
    """Check every role's spec now; construct each backend when it is first used.

    ``overrides`` maps roles to ready-made objects (tests, embedding applications).
    """
    manager = manager or MODELS
    makers: dict[str, Callable[[], Any]] = {}
    for role in PRIOR_ROLES:
        if overrides and role in overrides:
            obj = overrides[role]
            makers[role] = lambda obj=obj: obj
            continue
        spec = cfg.priors.get(role, "classical")
        backend, location = parse_spec(spec)
        known = REGISTRY[role]
        if backend not in known:
            raise PriorError(f"unknown {role} prior {backend!r}; available: {', '.join(sorted(known))}")
        info = known[backend]
        _check_location(role, backend, info, location)
        options = dict(cfg.prior_options.get(role, {}))

        def make(info=info, location=location, options=options):
            factory = _resolve(info.target)
            return factory() if info.plain else factory(location, options, cfg, manager)

        makers[role] = make
    priors = Priors(makers, dict(cfg.priors))
    classical = [r for r in ("anchor", "pointmap")
                 if not (overrides and r in overrides) and parse_spec(cfg.priors.get(r, "classical"))[0] == "classical"]
    if len(classical) == 2:
        # the bridge matches A with B through classical pointmaps of its own; the coarse stage
        # then matches the same photos through the pointmap role: they share the features
        # (and the photos placed apart are lifted with the depth role's depth)
        makers["anchor"] = lambda: _classical_anchor(
            None, {}, cfg, manager,
            pointmaps=_classical_pointmaps(None, {}, cfg, manager).sharing_features_of(priors.get("pointmap")),
            depth=priors.get("depth"))
    return priors
