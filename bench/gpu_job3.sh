#!/usr/bin/env bash
# GPU session 3 (H100/H200, carry .whl and .gpu), after the fix of the deformation's divergence (bounded log-scale
# offsets, the minimal-deformation loss): the CUDA tests and, beside them, the DAVIS
# clip end to end with the sc4dgs preset (calibration from scratch, 20k steps, ns-eval, fixed-camera and bullet-time
# renders), all at once. Logs under $OUT (at most 8 files). Extra arguments go to ns-train (e.g.
# --max-num-iterations 6000); TRAIN_LIMIT_S bounds the training (default 320 s).
export PYTHONUNBUFFERED=1
LOG=$OUT/main.log
source bench/gpu_setup.sh > /tmp/setup.log 2>&1 || { tail -20 /tmp/setup.log | tee -a "$LOG"; exit 1; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG"
D=.gpu/data/davis-bmx-trees W=/tmp/job3
rm -rf $W; mkdir -p $W/davis $W/renders
cp -r $D/images $D/masks $W/davis/   # no calibration cache: timed from scratch
(timeout ${TESTS_LIMIT_S:-290} bash bench/gpu_tests.sh > "$OUT/cuda_tests.log" 2>&1; echo "cuda tests rc $?" | tee -a "$LOG") &
TRAIN_ARGS=("$@")
davis() {
  local t0=$(date +%s) cfg=$W/runs/davis/sc4dgs/run/config.yml
  timeout ${TRAIN_LIMIT_S:-320} ns-train sc4dgs --data $W/davis --output-dir $W/runs --experiment-name davis --timestamp run \
    --vis tensorboard --steps-per-eval-all-images 1000000 --viewer.quit-on-train-completion True "${TRAIN_ARGS[@]}" \
    > "$OUT/davis-train.log" 2>&1 || return 1
  local t1=$(date +%s)
  timeout 45 ns-eval --load-config $cfg --output-path $W/davis-eval.json > $W/davis-eval.log 2>&1 || return 2
  local t2=$(date +%s)
  echo "davis: calibration + training $((t1 - t0)) s, eval $((t2 - t1)) s, total $((t2 - t0)) s" | tee -a "$LOG"
  cat $W/davis-eval.json >> "$LOG"
  for kind in fixed bullet-time; do
    sc4dgs-camera-path --load-config $cfg --output-path $W/$kind.json --kind $kind --num-frames 40 --time 0.5 \
      >> $W/render.log 2>&1
    timeout 20 ns-render camera-path --load-config $cfg --camera-path-filename $W/$kind.json \
      --output-path $W/renders/$kind --output-format images >> $W/render.log 2>&1
  done
  tar czf "$OUT/davis.tgz" -C $W renders davis-eval.json davis-eval.log render.log
}
davis; echo "davis rc $?" | tee -a "$LOG"
wait
echo done | tee -a "$LOG"
