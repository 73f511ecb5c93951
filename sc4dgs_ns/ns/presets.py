"""Method presets as files: one YAML file per ``ns-train`` method in ``sc4dgs_ns/configs/``, read here and applied
over the defaults of :func:`sc4dgs_ns.ns.method.sc4dgs_trainer_config`; the table in ``sc4dgs_ns/configs/README.md``
is generated from the same files (:func:`presets_table`, checked by the tests).

A preset file holds ``method`` (the ``ns-train`` name), ``description`` (shown by ``ns-train --help``), ``data``
(what it is for) and ``config``: fields of nerfstudio's ``TrainerConfig``, nested as on the command line
(``pipeline: {model: {deformation_warmup_steps: 1000}}`` is ``--pipeline.model.deformation-warmup-steps 1000``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List

CONFIGS_DIR = Path(__file__).resolve().parents[1] / "configs"
"""The preset files (package data)."""

PRESET_NAMES = ("sc4dgs", "sc4dgs-long", "sc4dgs-cpu-smoke")
"""The presets, in the order of the docs table; each is ``CONFIGS_DIR / f"{name}.yaml"``."""

_KEYS = {"method", "description", "data", "config"}


@dataclass(frozen=True)
class Preset:
    """One preset file."""

    method: str
    """The ``ns-train`` method name (the file's stem)."""
    description: str
    """One line for ``ns-train --help``."""
    data: str
    """The videos it is meant for."""
    config: Dict[str, Any]
    """``TrainerConfig`` fields to set, nested as the config tree."""
    path: Path
    """The file it was read from."""


def load_preset(path: Path) -> Preset:
    """Read and check the shape of one preset file (the values are checked by :func:`apply_overrides`)."""
    import yaml

    data = yaml.safe_load(Path(path).read_text())
    if not isinstance(data, dict) or set(data) != _KEYS:
        raise ValueError(f"{path}: a preset holds exactly the keys {sorted(_KEYS)}")
    if data["method"] != Path(path).stem or not isinstance(data["config"], dict):
        raise ValueError(f"{path}: 'method' must be the file's name and 'config' a mapping")
    return Preset(method=data["method"], description=data["description"], data=data["data"], config=data["config"],
                  path=Path(path))


def load_presets() -> List[Preset]:
    """Every preset, in :data:`PRESET_NAMES` order."""
    return [load_preset(CONFIGS_DIR / f"{name}.yaml") for name in PRESET_NAMES]


def apply_overrides(target: Any, overrides: Dict[str, Any], where: str) -> None:
    """Set ``overrides`` on the dataclass (or dict) ``target`` in place, recursing into nested dataclasses and dicts.

    Only existing fields can be set, with a value of the field's current type (lists become tuples where the field
    holds a tuple; an int is accepted for a float); ``where`` names the file in errors.
    """
    for key, value in overrides.items():
        name = f"{where}.{key}"
        if isinstance(target, dict):
            if key not in target:
                raise ValueError(f"{name}: no such setting (known: {sorted(target)})")
            current = target[key]
        else:
            if key not in {f.name for f in dataclasses.fields(target)}:
                raise ValueError(f"{name}: no such setting in {type(target).__name__}")
            current = getattr(target, key)
        if isinstance(value, dict) and (dataclasses.is_dataclass(current) or isinstance(current, dict)):
            apply_overrides(current, value, name)
            continue
        if isinstance(current, tuple) and isinstance(value, list):
            value = tuple(value)
        elif isinstance(current, float) and type(value) is int:
            value = float(value)
        if current is not None and type(value) is not type(current):
            raise ValueError(f"{name}: {value!r} is a {type(value).__name__}, the setting a {type(current).__name__}")
        if isinstance(target, dict):
            target[key] = value
        else:
            setattr(target, key, value)


def flatten(overrides: Dict[str, Any], prefix: str = "") -> Dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    flat: Dict[str, Any] = {}
    for key, value in overrides.items():
        if isinstance(value, dict):
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def presets_table(presets: List[Preset]) -> str:
    """The Markdown table of ``sc4dgs_ns/configs/README.md``: one row per preset with every setting it changes."""
    rows = ["| preset | for | steps | settings over the defaults, as `ns-train` options |", "| --- | --- | --- | --- |"]
    for preset in presets:
        flat = flatten(preset.config)
        steps = flat.pop("max_num_iterations")
        settings = ", ".join(f"`--{key.replace('_', '-')} {_cli_value(value)}`" for key, value in flat.items())
        rows.append(f"| `{preset.method}` | {preset.data} | {steps} | {settings} |")
    return "\n".join(rows)


def _cli_value(value: Any) -> str:
    """A preset value as ``ns-train`` (tyro) takes it on the command line."""
    if isinstance(value, (list, tuple)):
        return " ".join(str(v) for v in value)
    return str(value)
