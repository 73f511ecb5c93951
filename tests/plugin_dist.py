"""The plugin as nerfstudio discovers it: a distribution whose entry points are those of this checkout's
``pyproject.toml`` (or none), shadowing the installed ``sc4dgs-ns`` metadata in subprocesses.

``importlib.metadata`` keeps the first distribution of a name along ``sys.path``, so a ``*.dist-info`` folder in a
directory put first on ``PYTHONPATH`` replaces the installed one's entry points: the tests check what
``pyproject.toml`` declares, also where the installed (editable) metadata predates it.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NERFSTUDIO_GROUPS = ("nerfstudio.method_configs", "nerfstudio.dataparser_configs")


def declared_entry_points() -> dict[str, dict[str, str]]:
    """``{group: {name: "module:attribute"}}`` of the nerfstudio entry points in ``pyproject.toml``."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return {group: dict(project["entry-points"][group]) for group in NERFSTUDIO_GROUPS}


def plugin_pythonpath(folder: Path, with_plugin: bool = True) -> str:
    """Write into ``folder`` the ``sc4dgs-ns`` metadata with the entry points of ``pyproject.toml`` (``with_plugin``)
    or none (nerfstudio without the plugin); return a ``PYTHONPATH`` that finds it first, then this checkout."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    dist = Path(folder) / f"sc4dgs_ns-{project['version']}.dist-info"
    dist.mkdir(parents=True, exist_ok=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    sections = [f"[{group}]\n" + "".join(f"{name} = {value}\n" for name, value in entries.items())
                for group, entries in declared_entry_points().items()] if with_plugin else []
    (dist / "entry_points.txt").write_text("\n".join(sections))
    return os.pathsep.join(p for p in (str(folder), str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
