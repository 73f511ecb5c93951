"""Issue 12, item 8: every command of the fenced code blocks of README.md and configs/README.md runs, in the README's
own spelling, on a small scene (ns-train with a few steps: the options below are added right after the method name;
``outputs/.../config.yml`` is the run the README's own ns-train made)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from readme_commands import fenced_commands  # noqa: E402
from viser_client import ns_viewer  # noqa: E402

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
PRESETS_READMES = (ROOT / "configs" / "README.md", ROOT / "sc4dgs_ns" / "configs" / "README.md")
READMES = [ROOT / "README.md", *(p for p in PRESETS_READMES if p.is_file())]
"""The README and the presets' one (in configs/, or beside the preset files in sc4dgs_ns/configs/)."""
SCENE_PLACEHOLDERS = ("my_scene/", "scene/", "tiny_scene/")
VIDEO_PLACEHOLDER = "clip.mp4"
"""A phone video: the README's scene rendered as an mp4 (no masks), in a folder of its own."""
RUN_PLACEHOLDER = "outputs/.../config.yml"
NOT_RUN = {
    ("make", "example"): "installs .venv and runs the example: what CI's fresh clone does (.ci/)",
    ("make", "test"): "runs this very test suite",
    ("source", ".venv/bin/activate"): "shell setup; the venv's activate script is checked instead",
}
FEW_STEPS = ["--max-num-iterations", "2", "--vis", "tensorboard", "--pipeline.datamanager.camera-res-scale-factor",
             "0.5"]
"""Added to each ns-train: two steps, no viewer server, half resolution (the CPU rasterizer's cost grows with the
pixels; ns-render renders at the training cameras' size)."""


def _commands() -> list[list[str]]:
    return [c for readme in READMES for c in fenced_commands(readme)]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", MPLBACKEND="Agg")


def _substitute(argv: list[str], scene: Path, video: Path, run_config: str) -> list[str]:
    out = []
    for token in argv:
        if token in SCENE_PLACEHOLDERS:
            token = f"{scene}/"
        elif token == VIDEO_PLACEHOLDER:
            token = str(video)
        out.append(token.replace(RUN_PLACEHOLDER, run_config))
    return out


def _experiment(argv: list[str]) -> str:
    """nerfstudio's experiment name of an ns-train command: its --data folder's name (a video's folder)."""
    data = Path(argv[argv.index("--data") + 1])
    return (data.parent if data.suffix else data).name


def _write_video(frames_dir: Path, video: Path, fps: float = 12.0) -> None:
    import cv2

    paths = sorted(frames_dir.glob("*.png"))
    first = cv2.imread(str(paths[0]))
    video.parent.mkdir(parents=True)
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), fps, (first.shape[1], first.shape[0]))
    for path in paths:
        writer.write(cv2.imread(str(path)))
    writer.release()


def test_readme_commands_are_all_covered():
    commands = _commands()
    assert any(c[0] == "ns-train" for c in commands) and any(c[0] == "sc4dgs-camera-path" for c in commands)
    unknown = [c for c in commands if tuple(c) not in NOT_RUN and c[0] not in ("ns-train", "ns-viewer", "ns-eval",
                                                                                   "ns-render", "sc4dgs-camera-path")]
    assert unknown == [], f"README commands this test does not know how to run: {unknown}"
    assert (Path(sys.executable).parent / "activate").is_file()


def test_readme_has_no_rejected_spelling():
    """The dataparser's options go after its subcommand (``sc4dgs-data --use-reference-cameras True``): the
    ``--pipeline.datamanager.dataparser.*`` form is rejected by ns-train."""
    for readme in READMES:
        assert "--pipeline.datamanager.dataparser." not in readme.read_text(), readme


def test_readme_commands_run(small_orbit, tmp_path):
    scene = tmp_path / "scene"
    shutil.copytree(small_orbit, scene)
    video = tmp_path / "phone" / VIDEO_PLACEHOLDER
    _write_video(small_orbit / "images", video)
    commands = [c for c in _commands() if tuple(c) not in NOT_RUN]
    first_train = next(i for i, c in enumerate(commands) if c[0] == "ns-train")
    first_argv = _substitute(commands[first_train], scene, video, "")
    run_config = f"outputs/{_experiment(first_argv)}/{first_argv[1]}/readme{first_train}/config.yml"
    batch, expected_runs, viewer = [], {}, None
    for i, argv in enumerate(commands):
        argv = _substitute(argv, scene, video, run_config)
        if argv[0] == "ns-train":
            argv = [*argv[:2], *FEW_STEPS, "--timestamp", f"readme{i}", *argv[2:]]
            expected_runs[f"outputs/{_experiment(argv)}/{argv[1]}/readme{i}/config.yml"] = commands[i]
        if argv[0] == "ns-viewer":  # runs until stopped: started on its own below
            viewer = argv
            continue
        batch.append(argv)
    (tmp_path / "commands.json").write_text(json.dumps(batch))
    result = subprocess.run([sys.executable, str(Path(__file__).parent / "readme_commands.py"), "commands.json",
                             "statuses.json"], cwd=tmp_path, capture_output=True, text=True, timeout=1500, env=_env())
    assert (tmp_path / "statuses.json").is_file(), result.stderr[-5000:]
    statuses = json.loads((tmp_path / "statuses.json").read_text())
    print("\n".join(line for line in result.stderr.splitlines() if line.startswith("[readme]")))
    failed = [(" ".join(argv), status) for argv, status in zip(batch, statuses) if status != 0]
    assert failed == [], "\n".join(line for line in result.stderr.splitlines() if "[readme]" in line or
                                   "rror" in line)[-5000:]

    for config, readme_argv in expected_runs.items():  # each run exists and took the README's overrides
        saved = (tmp_path / config).read_text()
        spelled = " ".join(readme_argv)
        for option, value in re.findall(r"--([\w.-]+) (True|False|all)\b", spelled):
            field = option.split(".")[-1].replace("-", "_")
            assert re.search(rf"\b{field}: {value.lower() if value != 'all' else 'all'}\b", saved), (spelled, field)
    assert "psnr" in json.loads((tmp_path / "eval.json").read_text())["results"]
    assert json.loads((tmp_path / "bullet.json").read_text())["camera_path"]
    assert (tmp_path / "bullet.mp4").stat().st_size > 0

    assert viewer is not None
    _viewer_starts(viewer, tmp_path)


def _viewer_starts(argv: list[str], cwd: Path, timeout_s: float = 300.0) -> None:
    """``ns-viewer`` as the README spells it loads the run and serves it (its websocket URL printed); stopped then."""
    with ns_viewer([str(Path(sys.executable).parent / argv[0]), *argv[1:]], _env(), cwd=cwd, timeout_s=timeout_s):
        pass
