"""The shell commands of a markdown file's fenced code blocks, and a runner that executes console-script commands
one after the other in one Python process (``python readme_commands.py COMMANDS.json RESULTS.json``): nerfstudio
and torch are imported once instead of once per command."""

from __future__ import annotations

import json
import re
import shlex
import sys
import time
import traceback
from importlib.metadata import entry_points
from pathlib import Path


def fenced_commands(markdown: Path) -> list[list[str]]:
    """Every command line of the fenced code blocks (continuations joined, ``# comments`` dropped), split as the
    shell would."""
    commands = []
    for block in re.findall(r"^```[\w-]*\n(.*?)^```", markdown.read_text(), flags=re.S | re.M):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.split(r"\s#", line, maxsplit=1)[0].strip()
            if line:
                commands.append(shlex.split(line))
    return commands


def run_console_commands(commands: list[list[str]]) -> list[int]:
    """Run each ``[script, *args]`` through its console-script entry point, as the shell would; exit statuses."""
    statuses = []
    for argv in commands:
        (entry,) = entry_points(group="console_scripts", name=argv[0])
        sys.argv = list(argv)
        tic = time.perf_counter()
        status = 0
        try:
            entry.load()()
        except SystemExit as exc:
            status = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except Exception:  # noqa: BLE001  (reported as the command's failure)
            traceback.print_exc()
            status = 1
        print(f"[readme] {shlex.join(argv)} -> {status} ({time.perf_counter() - tic:.1f} s)", file=sys.stderr,
              flush=True)
        statuses.append(status)
    return statuses


if __name__ == "__main__":
    Path(sys.argv[2]).write_text(json.dumps(run_console_commands(json.loads(Path(sys.argv[1]).read_text()))))
