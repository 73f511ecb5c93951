"""Tests for sc4dgs_ns/ns/presets.py and the preset files (sc4dgs_ns/configs/): each is a registered method holding
exactly the file's values, their table in the README is generated from them, and a wrong field or type in a file is
an error naming it."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from plugin_dist import declared_entry_points
from sc4dgs_ns.ns.presets import (CONFIGS_DIR, PRESET_NAMES, apply_overrides, flatten, load_preset, load_presets,
                                  presets_table)

README = CONFIGS_DIR / "README.md"


def test_readme_table_is_generated_from_the_files():
    text = README.read_text()
    begin, end = text.index("<!-- BEGIN presets table"), text.index("<!-- END presets table -->")
    table = text[text.index("\n", begin) + 1:end].strip()
    assert table == presets_table(load_presets()), "regenerate the table with sc4dgs_ns.ns.presets.presets_table"


def test_every_method_entry_point_has_its_preset_file():
    methods = declared_entry_points()["nerfstudio.method_configs"]
    assert sorted(methods) == sorted(PRESET_NAMES) == sorted(p.stem for p in CONFIGS_DIR.glob("*.yaml"))
    assert [p.method for p in load_presets()] == list(PRESET_NAMES)


def test_registered_methods_hold_the_file_values():
    """The MethodSpecification constants (what the entry points name) against the files, through nerfstudio."""
    entries = declared_entry_points()["nerfstudio.method_configs"]
    code = ("import json, sc4dgs_ns.ns.method as m\n"
            "from sc4dgs_ns.ns.presets import flatten, load_preset, CONFIGS_DIR\n"
            "def get(obj, path):\n"
            "    for key in path.split('.'):\n"
            "        obj = obj[key] if isinstance(obj, dict) else getattr(obj, key)\n"
            "    return list(obj) if isinstance(obj, tuple) else obj\n"
            "out = {}\n"
            f"for name, value in {entries!r}.items():\n"
            "    spec = getattr(m, value.split(':')[1])\n"
            "    preset = load_preset(CONFIGS_DIR / f'{name}.yaml')\n"
            "    out[name] = {'method': spec.config.method_name, 'description': spec.description,\n"
            "                 'values': {k: get(spec.config, k) for k in flatten(preset.config)},\n"
            "                 'scheduler_steps': spec.config.optimizers['deformation']['scheduler'].max_steps}\n"
            "print(json.dumps(out))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    registered = json.loads(result.stdout.splitlines()[-1])
    for preset in load_presets():
        got = registered[preset.method]
        assert got["method"] == preset.method and got["description"] == preset.description
        assert got["values"] == flatten(preset.config)
        assert got["scheduler_steps"] == preset.config["max_num_iterations"]  # schedules follow the run length


@dataclass
class _Inner:
    depth: int = 8
    skips: tuple[int, ...] = (4,)


@dataclass
class _Outer:
    lr: float = 1e-3
    name: str = "a"
    inner: _Inner = field(default_factory=_Inner)
    groups: dict = field(default_factory=lambda: {"means": {"lr": 1.0}})


def test_overrides_set_nested_fields_and_reject_unknown_ones():
    target = _Outer()
    apply_overrides(target, {"lr": 2, "inner": {"skips": [1, 2]}, "groups": {"means": {"lr": 0.5}}}, "f.yaml")
    assert target.lr == 2.0 and isinstance(target.lr, float)
    assert target.inner == _Inner(depth=8, skips=(1, 2))
    assert target.groups == {"means": {"lr": 0.5}}
    with pytest.raises(ValueError, match=r"f\.yaml\.inner\.width: no such setting"):
        apply_overrides(_Outer(), {"inner": {"width": 3}}, "f.yaml")
    with pytest.raises(ValueError, match=r"f\.yaml\.groups\.quats: no such setting"):
        apply_overrides(_Outer(), {"groups": {"quats": {}}}, "f.yaml")
    with pytest.raises(ValueError, match=r"f\.yaml\.lr: '1e-4' is a str"):  # YAML 1.1 reads 1e-4 as a string
        apply_overrides(_Outer(), {"lr": "1e-4"}, "f.yaml")


def test_malformed_preset_files_are_rejected(tmp_path: Path):
    good = (CONFIGS_DIR / "sc4dgs.yaml").read_text()
    renamed = tmp_path / "other.yaml"
    renamed.write_text(good)
    with pytest.raises(ValueError, match="file's name"):
        load_preset(renamed)
    missing = tmp_path / "sc4dgs.yaml"
    missing.write_text(good.replace("data:", "dataset:"))
    with pytest.raises(ValueError, match="exactly the keys"):
        load_preset(missing)
