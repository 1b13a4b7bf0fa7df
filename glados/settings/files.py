"""Settings from the outside: a preset, a TOML file, ``--set key=value``, ``--prior role=spec``.

``load_config("cpu", toml_path, ["expand.fit_steps=64"], ["depth=onnx:/m.onnx"])`` builds
a :class:`~glados.settings.config.Config`; ``describe_settings()`` lists every setting with its
meaning and default (``glados --help-settings``).
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any, Iterator

from .config import PRIOR_ROLES, Config, ConfigError, preset

__all__ = ["load_config", "describe_settings", "iter_settings"]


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


def _set(data: dict, item: str) -> None:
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
        raise ConfigError(f"--set {key}: unknown setting {parts[-1]!r} (glados --help-settings lists them)")
    node[parts[-1]] = _parse_value(value.strip())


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
        _set(data, item)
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


def iter_settings(obj: Any = None, prefix: str = "") -> Iterator[tuple[str, Any, str]]:
    """(dotted key, value, meaning) of every setting of ``obj`` (default: the cpu preset)."""
    obj = preset("cpu") if obj is None else obj
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from iter_settings(value, key + ".")
        else:
            yield key, value, f.metadata.get("help", "")


def describe_settings(preset_name: str = "cpu") -> str:
    """Every setting, its value in the preset and its meaning, one line each."""
    rows = list(iter_settings(preset(preset_name)))
    width = max(len(k) for k, _, _ in rows)
    lines = [f"settings of the {preset_name} preset (--set KEY=VALUE, or a TOML table per section):"]
    for key, value, meaning in rows:
        lines.append(f"  {key:<{width}}  {value!r:<14}  {meaning}")
    return "\n".join(lines)
