"""Compatibility fixes for nerfstudio 1.1.5 in our environment (torch >= 2.6, no system ffmpeg).

**Checkpoints.** Let ``torch.load`` read nerfstudio checkpoints safely.

Since torch 2.6, ``torch.load`` defaults to ``weights_only=True``; nerfstudio's ``ns-eval``, ``ns-viewer`` and
resumed training call it without arguments. A nerfstudio checkpoint (``trainer.save_checkpoint``: step, pipeline
state dict, Adam and scheduler state dicts, GradScaler state) holds only tensors and Python builtins, except for the
learning rates: nerfstudio's schedulers compute them with numpy, so ``optimizers.*.param_groups[*].lr`` and
``schedulers.*._last_lr`` are ``numpy.float64`` scalars. Unpickling those needs exactly three numpy globals, which
are safe to allow (they only rebuild a scalar from its dtype and raw bytes).

**Videos.** ``ns-render`` writes videos through mediapy, which needs an ``ffmpeg`` executable on PATH; where the
system has none, :func:`use_bundled_ffmpeg` adds the venv's link to the binary the ``imageio-ffmpeg`` wheel ships.

**Errors.** An uncaught :class:`~sc4dgs_ns.errors.InputError` prints one line
(:func:`~sc4dgs_ns.errors.install_excepthook`), and Ctrl-C prints ``interrupted`` and exits with status 130
(:func:`~sc4dgs_ns.errors.install_interrupt_handler`; nerfstudio's ns-train would print a traceback and exit 0).

Importing this module changes nothing: :func:`install_hooks` installs them all, and our DataParser calls it when it is
constructed, i.e. only in a process that works on an sc4dgs run (``ns-train sc4dgs``, ``ns-eval``/``ns-viewer``/
``ns-render`` on one), never in one that only discovers the plugin (``ns-train nerfacto``).
"""

from __future__ import annotations

import numpy as np
import torch

from sc4dgs_ns.errors import install_excepthook, install_interrupt_handler


def checkpoint_safe_globals() -> list[tuple[object, str]]:
    """(object, pickled name) pairs that nerfstudio checkpoints need beyond torch's weights-only defaults."""
    scalar = np.float64(0.0).__reduce__()[0]  # numpy.core.multiarray.scalar (numpy._core.multiarray in numpy 2)
    float64_dtype = type(np.dtype(np.float64))  # numpy.dtypes.Float64DType
    return [
        (scalar, "numpy.core.multiarray.scalar"),
        (scalar, "numpy._core.multiarray.scalar"),
        (np.dtype, "numpy.dtype"),
        (float64_dtype, f"{float64_dtype.__module__}.{float64_dtype.__qualname__}"),
    ]


def register_checkpoint_safe_globals() -> None:
    """Allow nerfstudio checkpoints in ``torch.load(..., weights_only=True)``; idempotent and cheap (set union)."""
    torch.serialization.add_safe_globals(checkpoint_safe_globals())


def use_bundled_ffmpeg() -> None:
    """Put the ``ffmpeg`` beside the interpreter on PATH when the system has none (``ns-render`` looks it up with
    ``shutil.which``). ``scripts/install.sh`` links it there from the ``imageio-ffmpeg`` wheel. Cheap: one lookup."""
    import os
    import shutil
    import sys

    if shutil.which("ffmpeg") is not None:
        return
    bin_dir = os.path.dirname(sys.executable)
    if os.access(os.path.join(bin_dir, "ffmpeg"), os.X_OK):
        os.environ["PATH"] = bin_dir + os.pathsep + os.environ.get("PATH", "")


def install_hooks() -> None:
    """The process-wide changes an sc4dgs run needs: one-line input errors and Ctrl-C, nerfstudio checkpoints
    under ``torch.load``'s weights-only default, an ``ffmpeg`` for ``ns-render``. Idempotent."""
    install_excepthook()
    install_interrupt_handler()
    register_checkpoint_safe_globals()
    use_bundled_ffmpeg()
