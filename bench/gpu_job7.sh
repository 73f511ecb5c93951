#!/usr/bin/env bash
# The phone-video path on a GPU (H100/H200; carry .whl and .gpu): `ns-train sc4dgs --data clip.mp4` on a video with
# nothing beside it (.gpu/clip/clip.mp4: the 80 DAVIS bmx-trees frames written as an mp4 here, see bench/README.md),
# so the frames are decoded, the motion masks estimated, the cameras calibrated and the model trained in one
# command; then ns-eval, the estimated masks' IoU against DAVIS's given masks, and the CUDA tests within
# TESTS_LIMIT_S but the DAVIS end-to-end one (this run covers its path, with estimated masks instead of the given
# ones). Logs under $OUT as it goes. MASKS=given puts DAVIS's given masks beside the video instead (the baseline of
# the same training with the masks known; no mask estimation, no IoU). Where the CPU-bound mask stage would not fit
# one call's 600 s beside the training, split it over two back-to-back calls on the warm machine: STAGE=calibrate
# (sc4dgs-calibrate on the same video, within CALIB_LIMIT_S) and then STAGE=train (the rest; ns-train finds the
# calibration cached beside the video and reuses it). STAGE=all (default) does both in one call. CKPT_EVERY=K keeps
# a checkpoint every K steps and runs ns-eval on each instead of the last only (held-out metrics against training
# length, in one run; each evaluation takes up to 90 s of the call).
export PYTHONUNBUFFERED=1
LOG=$OUT/main.log
source bench/gpu_setup.sh > /tmp/setup.log 2>&1 || { tail -20 /tmp/setup.log | tee -a "$LOG"; exit 1; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG"
python3 -c "import cv2, torch, gsplat; print('cv2', cv2.__version__, 'torch', torch.__version__, 'gsplat', gsplat.__version__)" | tee -a "$LOG"
W=/tmp/job7
case "${MASKS:-auto}" in auto|given) ;; *) echo "MASKS must be auto or given, not $MASKS" | tee -a "$LOG"; exit 2;; esac
case "${STAGE:=all}" in
  all|calibrate|train) ;;
  *) echo "STAGE must be all, calibrate or train" | tee -a "$LOG"; exit 2;;
esac
if [ "$STAGE" != train ]; then
  rm -rf $W; mkdir -p $W/clip
  cp .gpu/clip/clip.mp4 $W/clip/
  [ "${MASKS:-auto}" = given ] && cp -r .gpu/data/davis-bmx-trees/masks $W/clip/masks
elif [ ! -f $W/clip/sc4dgs/calibration.json ]; then
  echo "STAGE=train: no calibration in $W (run STAGE=calibrate first, on the same warm machine)" | tee -a "$LOG"; exit 2
else
  rm -rf $W/runs $W/eval*.json $W/eval*.log  # an earlier training's checkpoint or metrics must not stand in
fi
USED=$([ -d $W/clip/masks ] && echo given || echo estimated)  # STAGE=train: whatever STAGE=calibrate put there
echo "stage $STAGE, masks: $USED, iterations ${ITERS:-3000}" | tee -a "$LOG"
if [ "$STAGE" = calibrate ]; then
  t0=$(date +%s)
  timeout ${CALIB_LIMIT_S:-570} sc4dgs-calibrate --data $W/clip/clip.mp4 > "$OUT/calibrate.log" 2>&1
  rc=$?
  echo "sc4dgs-calibrate rc $rc after $(( $(date +%s) - t0 )) s" | tee -a "$LOG"
  tail -6 "$OUT/calibrate.log" >> "$LOG"
  mkdir -p $OUT/clip && cp $W/clip/sc4dgs/masks.png $W/clip/sc4dgs/calibration.json $OUT/clip/ 2>/dev/null
  exit $rc
fi
t0=$(date +%s)
timeout ${TRAIN_LIMIT_S:-400} ns-train sc4dgs --data $W/clip/clip.mp4 --output-dir $W/runs --experiment-name clip \
  --timestamp run --vis tensorboard --max-num-iterations ${ITERS:-3000} --steps-per-eval-all-images 1000000 \
  --viewer.quit-on-train-completion True ${CKPT_EVERY:+--steps-per-save $CKPT_EVERY --save-only-latest-checkpoint False} \
  > "$OUT/train.log" 2>&1
echo "ns-train rc $? after $(( $(date +%s) - t0 )) s; $(ls $W/runs/clip/sc4dgs/run/nerfstudio_models 2>&1)" | tee -a "$LOG"
grep -iE "mask|calibrat|focal|frames" "$OUT/train.log" | grep -v Warning | head -20 >> "$LOG"
cfg=$W/runs/clip/sc4dgs/run/config.yml
if [ -z "${CKPT_EVERY:-}" ]; then
  timeout 90 ns-eval --load-config $cfg --output-path $W/eval.json > $W/eval.log 2>&1
  echo "ns-eval rc $?: $(python3 -c "import json; d=json.load(open('$W/eval.json')); print({k: round(v, 4) for k, v in d['results'].items()})" 2>&1)" | tee -a "$LOG"
else  # every checkpoint: a config copy naming the step (ns-eval loads load_step)
  for ck in $W/runs/clip/sc4dgs/run/nerfstudio_models/step-*.ckpt; do
    [ -e "$ck" ] || { echo "no checkpoint was saved" | tee -a "$LOG"; break; }
    n=$(basename $ck .ckpt); n=$((10#${n#step-}))
    sed "s/^load_step: null/load_step: $n/" $cfg > ${cfg%.yml}_$n.yml
    grep -q "^load_step: $n$" ${cfg%.yml}_$n.yml || echo "config.yml has no 'load_step: null' line" | tee -a "$LOG"
    rm -f $W/eval_$n.json
    timeout 90 ns-eval --load-config ${cfg%.yml}_$n.yml --output-path $W/eval_$n.json > $W/eval_$n.log 2>&1
    echo "ns-eval step $n rc $?: $(python3 -c "import json; d=json.load(open('$W/eval_$n.json')); print({k: round(v, 3) for k, v in d['results'].items() if 'std' not in k and 'rays' not in k})" 2>&1)" | tee -a "$LOG"
  done
fi
USED=$USED python3 - <<'PY' 2>&1 | tee -a "$LOG"
import glob, json, os, cv2, numpy as np
est = sorted(glob.glob("/tmp/job7/clip/sc4dgs/masks/*.png")); ref = sorted(glob.glob(".gpu/data/davis-bmx-trees/masks/*.png"))
if os.environ["USED"] == "estimated" and est:  # with given masks, sc4dgs/masks/ holds a copy of them
    a = np.stack([cv2.imread(p, cv2.IMREAD_GRAYSCALE) > 0 for p in est])
    b = np.stack([cv2.imread(p, cv2.IMREAD_GRAYSCALE) > 0 for p in ref])
    print(f"estimated masks: {len(est)} frames, {100 * a.mean():.2f} % moving (given {100 * b.mean():.2f} %), "
          f"IoU vs given {(a & b).sum() / max((a | b).sum(), 1):.3f}")
c = json.load(open(glob.glob("/tmp/job7/clip/sc4dgs/calibration.json")[0]))
print("calibration:", {k: c[k] for k in c if k in ("motion", "focal_px", "mean_reprojection_error_px", "num_frames", "timings_s")})
PY
mkdir -p $OUT/clip && cp $W/clip/sc4dgs/masks.png $W/clip/sc4dgs/calibration.json $W/eval*.json $OUT/clip/ 2>/dev/null
timeout ${TESTS_LIMIT_S:-80} bash bench/gpu_tests.sh -k "not real_clip" > "$OUT/cuda_tests.log" 2>&1
echo "cuda tests rc $?" | tee -a "$LOG"
tail -12 "$OUT/cuda_tests.log" >> "$LOG"
echo done | tee -a "$LOG"
