#!/usr/bin/env bash
# The motion-mask panel (bench/bench_mask_panel.py) on a GPU machine's 16 CPU cores: the estimator is CPU-only
# (numpy, OpenCV, scipy, all already there), so nothing is installed. Variants compared on the same scenes in one
# run; rows land in $OUT/panel.jsonl as they finish. PANEL_ARGS overrides the scenes and variants; WORKERS the
# worker count (default 16: on the H200 machine `nproc` said 1 while 16 workers ran side by side).
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD OMP_NUM_THREADS=1
LOG=$OUT/main.log
{ nproc; python3 -c "import cv2, numpy, scipy, rich; print('cv2', cv2.__version__, 'numpy', numpy.__version__, 'scipy', scipy.__version__)"; } | tee -a "$LOG"
timeout ${PANEL_LIMIT_S:-560} python3 bench/bench_mask_panel.py --workers ${WORKERS:-16} --workdir /tmp/mask_panel \
  --out "$OUT/panel.jsonl" ${PANEL_ARGS:-} >> "$LOG" 2>&1
echo "panel rc $?" | tee -a "$LOG"
