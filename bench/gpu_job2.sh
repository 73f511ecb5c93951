#!/usr/bin/env bash
# GPU session 2 (bare H100/H200, carry .whl and .gpu): the DAVIS clip end to end with the sc4dgs preset (fresh
# calibration, 20k steps, ns-eval, a fixed-camera and a bullet-time render), alongside the synthetic end-to-end
# comparisons (self-calibrated / GT / COLMAP cameras / splatfacto). Logs under $OUT (at most 8 files come back).
export PYTHONUNBUFFERED=1
LOG=$OUT/main.log
source bench/gpu_setup.sh > /tmp/setup.log 2>&1 || { tail -20 /tmp/setup.log | tee -a "$LOG"; exit 1; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG"
W=/tmp/work; mkdir -p $W/davis $W/renders
cp -r .gpu/data/davis-bmx-trees/images .gpu/data/davis-bmx-trees/masks $W/davis/   # no cache: timed from scratch
davis() {
  local t0=$(date +%s)
  ns-train sc4dgs --data $W/davis --output-dir $W/runs --experiment-name davis --timestamp run --vis tensorboard \
    --steps-per-eval-all-images 1000000 "$@" > "$OUT/davis-train.log" 2>&1 || return 1
  local t1=$(date +%s)
  local cfg=$W/runs/davis/sc4dgs/run/config.yml
  ns-eval --load-config $cfg --output-path $W/davis-eval.json > $W/davis-eval.log 2>&1
  local t2=$(date +%s)
  echo "davis: calibration+training $((t1 - t0)) s, eval $((t2 - t1)) s, total $((t2 - t0)) s" | tee -a "$LOG"
  cat $W/davis-eval.json >> "$LOG"
  for kind in fixed bullet-time; do
    sc4dgs-camera-path --load-config $cfg --output-path $W/$kind.json --kind $kind --num-frames 40 --time 0.5
    ns-render camera-path --load-config $cfg --camera-path-filename $W/$kind.json \
      --output-path $W/renders/$kind --output-format images > $W/render-$kind.log 2>&1
  done
  tar czf "$OUT/davis-renders.tgz" -C $W renders davis-eval.json davis-eval.log
}
davis_log() { davis "$@"; echo "davis rc $?" | tee -a "$LOG"; }
davis_log &
timeout 560 python3 bench/bench_end_to_end.py --scenes orbit rotate --frames 200 --iters 6000 \
  --variants selfcal gt colmap static --work-dir $W/e2e --colmap-models orbit .gpu/colmap/orbit \
  > "$OUT/e2e.log" 2>&1
echo "e2e rc $?" | tee -a "$LOG"
wait
tar czf "$OUT/e2e.tgz" -C $W/e2e --exclude='*.png' --exclude='*.ckpt' . 2>/dev/null
echo done | tee -a "$LOG"
