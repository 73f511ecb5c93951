"""Registration with nerfstudio: ns-train lists and documents sc4dgs, discovering the plugin loads no solver and
changes no global hook (those come with our DataParser), bad --data is one line."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from plugin_dist import plugin_pythonpath
from sc4dgs_ns.ns.presets import CONFIGS_DIR, flatten, load_preset

BIN = Path(sys.executable).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}  # tests/conftest.py: PYTHONPATH has this checkout and its entry points
NO_FFMPEG_PATH = os.pathsep.join(d for d in os.environ["PATH"].split(os.pathsep)
                                 if not os.access(os.path.join(d, "ffmpeg"), os.X_OK))
"""PATH without any ffmpeg (so that putting the bundled one there would show; other tests may have added it)."""
DISCOVERY_MODULES = {"sc4dgs_ns", "sc4dgs_ns.ns", "sc4dgs_ns.ns.dataparser", "sc4dgs_ns.calib",
                     "sc4dgs_ns.calib.config", "sc4dgs_ns.spe", "sc4dgs_ns.spe.config", "sc4dgs_ns.errors",
                     "sc4dgs_ns.compat", "sc4dgs_ns.masks", "sc4dgs_ns.masks.config"}
"""Everything of ours that importing the DataParser (nerfstudio's dataparser discovery) may load: no solver."""
NERFSTUDIO_DATAPARSER_IMPORTS = ("nerfstudio.cameras.cameras", "nerfstudio.data.dataparsers.base_dataparser",
                                 "nerfstudio.data.scene_box", "nerfstudio.plugins.registry_dataparser")
"""What ns/dataparser.py imports of nerfstudio (loaded before ours, so that only our own additions are compared)."""
PROBE = """
import json, os, sys
import torch

def hooks():
    names = [g[1] if isinstance(g, tuple) else f"{g.__module__}.{g.__qualname__}"
             for g in torch.serialization.get_safe_globals()]
    hook = sys.excepthook
    return {"excepthook": f"{hook.__module__}.{hook.__qualname__}", "safe_globals": sorted(names),
            "path": os.environ.get("PATH", "")}

before, loaded = hooks(), set(sys.modules)
%s
print("PROBE" + json.dumps({"before": before, "after": hooks(), "new_modules": sorted(set(sys.modules) - loaded)}))
"""
"""A subprocess that runs the given code and reports the global hooks before and after it, and the modules it loaded."""


def _run(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / args[0]), *args[1:]], capture_output=True, text=True, env=ENV,
                          timeout=timeout)


def _probe(code: str, env: dict | None = None) -> dict:
    env = {**(env or ENV), "PATH": NO_FFMPEG_PATH}
    # run outside the checkout: `python -c` puts the working directory first on sys.path, and the checkout's
    # sc4dgs_ns.egg-info (pip's editable build) would shadow the test's own metadata
    result = subprocess.run([sys.executable, "-c", PROBE % code], capture_output=True, text=True, env=env,
                            timeout=300, cwd=tempfile.gettempdir())
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads(next(line for line in result.stdout.splitlines() if line.startswith("PROBE"))[5:])


def test_ns_train_lists_the_methods_and_documents_sc4dgs():
    listing = _run("ns-train", "--help")
    assert listing.returncode == 0, listing.stderr[-2000:]
    for name in ("sc4dgs", "sc4dgs-long", "sc4dgs-cpu-smoke"):
        assert re.search(rf"[{{,]{re.escape(name)}[,}}]", listing.stdout), name
    method = _run("ns-train", "sc4dgs-cpu-smoke", "--help")
    assert method.returncode == 0, method.stderr[-2000:]
    flat = " ".join(method.stdout.split())
    preset = load_preset(CONFIGS_DIR / "sc4dgs-cpu-smoke.yaml")
    preset_options = [f"--{key.replace('_', '-')}" for key in flatten(preset.config)]
    for option in ("--pipeline.model.use-deformation", "sc4dgs-data", *preset_options):
        assert option in flat, option  # the preset file's settings are ns-train options


def test_importing_the_dataparser_loads_no_solver_and_changes_no_hook():
    report = _probe(f"import {', '.join(NERFSTUDIO_DATAPARSER_IMPORTS)}\n"
                    "loaded = set(sys.modules)\n"
                    "import sc4dgs_ns.ns.dataparser")
    assert report["after"] == report["before"]
    assert set(report["new_modules"]) <= DISCOVERY_MODULES, sorted(set(report["new_modules"]) - DISCOVERY_MODULES)


def test_constructing_the_dataparser_installs_the_hooks(tmp_path):
    report = _probe("from sc4dgs_ns.ns.dataparser import Sc4dgsDataParserConfig\n"
                    "before = hooks()\n"
                    f"Sc4dgsDataParserConfig(data={str(tmp_path)!r}).setup()")
    assert report["after"]["excepthook"] == "sc4dgs_ns.errors._excepthook"
    assert "numpy.dtype" in set(report["after"]["safe_globals"]) - set(report["before"]["safe_globals"])
    if os.access(BIN / "ffmpeg", os.X_OK):  # scripts/install.sh linked one: the parser puts it on PATH
        assert report["after"]["path"].split(os.pathsep)[0] == str(BIN) != report["before"]["path"].split(os.pathsep)[0]


@pytest.mark.slow
def test_ns_train_nerfacto_help_is_as_without_the_plugin(tmp_path):
    """The same exit status, hooks and modules of nerfstudio with the plugin's entry points as without them; the
    plugin adds its light modules and the ``sc4dgs-data`` choice of nerfstudio's dataparser list only."""
    code = ("from nerfstudio.scripts.train import entrypoint\n"
            "sys.argv = ['ns-train', 'nerfacto', '--help']\n"
            "try:\n    entrypoint()\nexcept SystemExit as exc:\n    assert exc.code == 0, exc.code")
    runs = {}
    for with_plugin in (True, False):
        env = {**ENV, "PYTHONPATH": plugin_pythonpath(tmp_path / str(with_plugin), with_plugin)}
        runs[with_plugin] = _probe(code, env)
    plugin, plain = runs[True], runs[False]
    added = set(plugin["new_modules"]) - set(plain["new_modules"])
    assert {m for m in added if not m.startswith("sc4dgs_ns")} == set()
    ours = {m for m in added if m.startswith("sc4dgs_ns.")}
    assert not {m for m in ours if m.startswith(("sc4dgs_ns.calib.", "sc4dgs_ns.spe."))} - DISCOVERY_MODULES
    assert "sc4dgs_ns.ns.method" in ours  # the plugin was discovered
    assert plugin["after"]["excepthook"] == plain["after"]["excepthook"]
    assert plugin["after"]["safe_globals"] == plain["after"]["safe_globals"]


@pytest.mark.slow
def test_ns_train_nerfacto_help_keeps_path(tmp_path):
    code = ("from nerfstudio.scripts.train import entrypoint\n"
            "sys.argv = ['ns-train', 'nerfacto', '--help']\n"
            "try:\n    entrypoint()\nexcept SystemExit:\n    pass")
    env = {**ENV, "PYTHONPATH": plugin_pythonpath(tmp_path, with_plugin=True)}
    report = _probe(code, env)
    assert report["after"]["path"] == report["before"]["path"]


def test_bad_data_is_one_line_and_non_zero(tmp_path):
    result = _run("ns-train", "sc4dgs-cpu-smoke", "--data", str(tmp_path / "missing"), "--output-dir",
                  str(tmp_path / "out"), "--vis", "tensorboard")
    assert result.returncode != 0
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "--data" in errors[0] and "missing" in errors[0], result.stderr[-2000:]


def test_ctrl_c_in_ns_train_is_one_line_and_status_130(tiny_scene, tmp_path):
    """Ctrl-C while ns-train trains: ``interrupted`` and exit status 130, as our own CLIs (nerfstudio alone prints
    its traceback and exits 0)."""
    import signal
    import threading
    import time

    cmd = [str(BIN / "ns-train"), "sc4dgs-cpu-smoke", "--data", str(tiny_scene), "--output-dir", str(tmp_path),
           "--max-num-iterations", "100000", "--vis", "tensorboard", "sc4dgs-data", "--use-reference-cameras",
           "True", "--output-dir", str(tmp_path / "calib"), "--min-seed-points", "200"]
    process = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(process.stdout), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 240
        while not any("Step (% Done)" in line or "train images" in line for line in list(out)):
            assert process.poll() is None and time.monotonic() < deadline, "".join(out)[-3000:]
            time.sleep(0.2)
        time.sleep(1.0)
        process.send_signal(signal.SIGINT)
        stderr = process.stderr.read()
        status = process.wait(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    reader.join(timeout=10)
    assert status == 130, stderr[-3000:]
    assert "interrupted" in stderr.splitlines()
    assert "Traceback" not in stderr and "Traceback" not in "".join(out)
