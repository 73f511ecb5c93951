#!/usr/bin/env bash
# DAVIS bmx-trees end to end on one GPU (H100/H200; carry .whl and .gpu), alone on the machine so its times are
# clean: calibration from scratch, ns-train with the sc4dgs preset, ns-eval, fixed-camera and bullet-time renders
# (as images: the GPU machines lack ffmpeg). Checkpoints every 2200 steps
# (never an opacity-reset step, a multiple of 3000), so a run cut by TRAIN_LIMIT_S (default 470 s) is still
# evaluated at its last checkpoint. Logs under $OUT as it goes. Extra arguments go to ns-train.
# RUN_TESTS=1 runs the CUDA tests (bench/gpu_tests.sh) afterwards, bounded by TESTS_LIMIT_S.
export PYTHONUNBUFFERED=1
LOG=$OUT/main.log
source bench/gpu_setup.sh > /tmp/setup.log 2>&1 || { tail -20 /tmp/setup.log | tee -a "$LOG"; exit 1; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG"
nvidia-smi --query-gpu=timestamp,memory.used,utilization.gpu --format=csv,noheader -l 10 > "$OUT/gpu-usage.log" &
D=.gpu/data/davis-bmx-trees W=/tmp/job3
rm -rf $W; mkdir -p $W/davis $W/renders
cp -r $D/images $D/masks $W/davis/   # no calibration cache: timed from scratch
cfg=$W/runs/davis/sc4dgs/run/config.yml
t0=$(date +%s)
timeout ${TRAIN_LIMIT_S:-470} ns-train sc4dgs --data $W/davis --output-dir $W/runs --experiment-name davis \
  --timestamp run --vis tensorboard --steps-per-eval-all-images 1000000 --steps-per-save 2200 \
  --save-only-latest-checkpoint True --viewer.quit-on-train-completion True "$@" > "$OUT/davis-train.log" 2>&1
echo "ns-train rc $? after $(( $(date +%s) - t0 )) s; checkpoint: $(ls $W/runs/davis/sc4dgs/run/nerfstudio_models 2>&1)" | tee -a "$LOG"
t1=$(date +%s)
timeout 60 ns-eval --load-config $cfg --output-path $W/davis-eval.json > $W/davis-eval.log 2>&1
echo "ns-eval rc $? in $(( $(date +%s) - t1 )) s" | tee -a "$LOG"
cat $W/davis-eval.json >> "$LOG" 2>&1
for kind in fixed bullet-time; do
  sc4dgs-camera-path --load-config $cfg --output-path $W/$kind.json --kind $kind --num-frames 40 --time 0.5 \
    >> $W/render.log 2>&1
  timeout 30 ns-render camera-path --load-config $cfg --camera-path-filename $W/$kind.json \
    --output-path $W/renders/$kind --output-format images >> $W/render.log 2>&1
  echo "render $kind rc $?" | tee -a "$LOG"
done
t2=$(date +%s)
timeout 60 sc4dgs-export --load-config $cfg --output-path $W/t05.ply --time 0.5 > $W/export.log 2>&1
echo "sc4dgs-export rc $? in $(( $(date +%s) - t2 )) s: $(ls -la $W/t05.ply 2>&1)" | tee -a "$LOG"
cp $W/davis/sc4dgs/tracks.npz $OUT/ 2>/dev/null
cp $W/davis/sc4dgs/calibration.json $W/davis/sc4dgs/tracks.png $W/davis/sc4dgs/trajectory.png $W/ 2>/dev/null
tar czf "$OUT/davis.tgz" -C $W renders davis-eval.json davis-eval.log render.log export.log calibration.json tracks.png \
  trajectory.png 2>/dev/null
if [ "${RUN_TESTS:-0}" = 1 ]; then
  timeout ${TESTS_LIMIT_S:-290} bash bench/gpu_tests.sh > "$OUT/cuda_tests.log" 2>&1
  echo "cuda tests rc $?" | tee -a "$LOG"
fi
echo done | tee -a "$LOG"
