#!/usr/bin/env bash
# GPU session 2 (H100/H200, carry .whl and .gpu): the DAVIS clip end to end with the sc4dgs preset (calibration from
# scratch, 20k steps, ns-eval, fixed-camera and bullet-time renders) and, beside it, synthetic orbit/rotate
# end-to-end comparisons (self-calibrated / GT / COLMAP cameras; nodeform = splatfacto-equivalent, parity-tested, since
# splatfacto itself downloads LPIPS weights at construction and the machine is offline). Logs under $OUT (at most 8 files).
export PYTHONUNBUFFERED=1
LOG=$OUT/main.log
source bench/gpu_setup.sh > /tmp/setup.log 2>&1 || { tail -20 /tmp/setup.log | tee -a "$LOG"; exit 1; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG"
W=/tmp/job2; rm -rf $W; mkdir -p $W/davis $W/renders
cp -r .gpu/data/davis-bmx-trees/images .gpu/data/davis-bmx-trees/masks $W/davis/   # no cache: timed from scratch
davis() {
  local t0=$(date +%s) cfg=$W/runs/davis/sc4dgs/run/config.yml
  timeout 420 ns-train sc4dgs --data $W/davis --output-dir $W/runs --experiment-name davis --timestamp run \
    --vis tensorboard --steps-per-eval-all-images 1000000 --viewer.quit-on-train-completion True "$@" \
    > "$OUT/davis-train.log" 2>&1 || return 1
  local t1=$(date +%s)
  timeout 90 ns-eval --load-config $cfg --output-path $W/davis-eval.json > $W/davis-eval.log 2>&1 || return 2
  local t2=$(date +%s)
  echo "davis: calibration + training $((t1 - t0)) s, eval $((t2 - t1)) s, total $((t2 - t0)) s" | tee -a "$LOG"
  cat $W/davis-eval.json >> "$LOG"
  for kind in fixed bullet-time; do
    sc4dgs-camera-path --load-config $cfg --output-path $W/$kind.json --kind $kind --num-frames 48 --time 0.5 \
      >> $W/render.log 2>&1
    timeout 60 ns-render camera-path --load-config $cfg --camera-path-filename $W/$kind.json \
      --output-path $W/renders/$kind --output-format images >> $W/render.log 2>&1
  done
  tar czf "$OUT/davis.tgz" -C $W renders davis-eval.json davis-eval.log render.log runs/davis/sc4dgs/run/config.yml
}
(davis; echo "davis rc $?" | tee -a "$LOG") &
timeout 480 python3 bench/bench_end_to_end.py --scenes orbit rotate --frames 100 --width 320 --height 180 \
  --supersample 1 --iters 4000 --variants selfcal gt colmap nodeform --work-dir $W/e2e \
  --colmap-models orbit .gpu/colmap/orbit > "$OUT/e2e.log" 2>&1
echo "e2e rc $?" | tee -a "$LOG"
wait
tar czf "$OUT/e2e.tgz" -C $W/e2e --exclude='*.png' --exclude='*.jpg' --exclude='*.ckpt' --exclude='*.mp4' . 2>/dev/null
echo done | tee -a "$LOG"
