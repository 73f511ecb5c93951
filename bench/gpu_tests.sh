#!/usr/bin/env bash
# The CUDA tests (pytest -m cuda) on a bare GPU machine, after `source bench/gpu_setup.sh`.
# Real data: SC4DGS_SHARED_DATA (default .gpu/data, a copy of ../shared/data/davis-bmx-trees carried with the job).
# Usage: bash bench/gpu_tests.sh [pytest args]     (output: the pytest log; exit status: pytest's)
set -uo pipefail
cd "$(dirname "$0")/.."
export SC4DGS_SHARED_DATA=${SC4DGS_SHARED_DATA:-$PWD/.gpu/data} PYTHONUNBUFFERED=1
python3 -m pytest -m cuda -q -rA -p no:cacheprovider tests "$@"
