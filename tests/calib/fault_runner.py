"""Run a CLI with a fault injected at its K-th file rename (every output is written as temp + rename):
``python fault_runner.py K kill|interrupt MODULE ARGS...``. ``kill`` SIGKILLs the process just before the rename,
``interrupt`` raises KeyboardInterrupt there (what Ctrl-C does); K past the last rename runs to the end."""

import importlib
import os
import signal
import sys

at, mode, module, *argv = sys.argv[1:]
real_replace = os.replace
done = [0]


def replace(src, dst):
    if done[0] == int(at):
        if mode == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        raise KeyboardInterrupt
    done[0] += 1
    return real_replace(src, dst)


os.replace = replace
sys.argv = [module, *argv]
importlib.import_module(module).entrypoint()
