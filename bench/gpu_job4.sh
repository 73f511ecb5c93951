#!/usr/bin/env bash
# DAVIS bmx-trees with the sc4dgs preset, two MLP precisions side by side on one GPU (H100/H200; carry .whl and
# .gpu): fp32 (the default) and bf16 (--pipeline.model.deformation.mixed-precision True) train at once for
# TRAIN_LIMIT_S (default 400 s) each, so their step counts compare under the same load; each is evaluated
# (ns-eval) at its last checkpoint (every 2200 steps: never an opacity-reset step, a multiple of 3000). The fp32
# run is then rendered (fixed camera and bullet time, as images) and exported (sc4dgs-export). With RUN_E2E=1 the
# CUDA end-to-end test runs beside them.
export PYTHONUNBUFFERED=1
LOG=$OUT/main.log
source bench/gpu_setup.sh > /tmp/setup.log 2>&1 || { tail -20 /tmp/setup.log | tee -a "$LOG"; exit 1; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG"
D=.gpu/data/davis-bmx-trees W=/tmp/job4
rm -rf $W; mkdir -p $W/renders
if [ "${RUN_E2E:-0}" = 1 ]; then
  (timeout ${E2E_LIMIT_S:-530} bash bench/gpu_tests.sh -k real_clip > "$OUT/cuda_e2e.log" 2>&1
   echo "cuda e2e test rc $?" | tee -a "$LOG") &
fi
train() {  # name, extra ns-train args...
  local name=$1; shift
  mkdir -p $W/$name && cp -r $D/images $D/masks $W/$name/
  local t0=$(date +%s)
  timeout ${TRAIN_LIMIT_S:-400} ns-train sc4dgs --data $W/$name --output-dir $W/runs --experiment-name $name \
    --timestamp run --vis tensorboard --steps-per-eval-all-images 1000000 --steps-per-save 2200 \
    --viewer.quit-on-train-completion True "$@" > "$OUT/$name-train.log" 2>&1
  echo "$name: ns-train rc $? after $(( $(date +%s) - t0 )) s; $(ls $W/runs/$name/sc4dgs/run/nerfstudio_models)" | tee -a "$LOG"
}
train fp32 & p1=$!
train bf16 --pipeline.model.deformation.mixed-precision True & p2=$!
wait $p1 $p2
for name in fp32 bf16; do
  timeout 60 ns-eval --load-config $W/runs/$name/sc4dgs/run/config.yml --output-path $W/$name-eval.json \
    > $W/$name-eval.log 2>&1
  echo "$name: ns-eval rc $?: $(python3 -c "import json,sys; d=json.load(open('$W/$name-eval.json')); print(d['checkpoint'].split('/')[-1], {k: round(v, 4) for k, v in d['results'].items()})" 2>&1)" | tee -a "$LOG"
done
cfg=$W/runs/fp32/sc4dgs/run/config.yml
for kind in fixed bullet-time; do
  sc4dgs-camera-path --load-config $cfg --output-path $W/$kind.json --kind $kind --num-frames 40 --time 0.5 \
    >> $W/render.log 2>&1
  timeout 40 ns-render camera-path --load-config $cfg --camera-path-filename $W/$kind.json \
    --output-path $W/renders/$kind --output-format images >> $W/render.log 2>&1
  echo "render $kind rc $?: $(ls $W/renders/$kind 2>/dev/null | wc -l) images" | tee -a "$LOG"
done
timeout 60 sc4dgs-export --load-config $cfg --output-path $W/t05.ply --time 0.5 > $W/export.log 2>&1
echo "sc4dgs-export rc $?: $(ls -la $W/t05.ply 2>&1)" | tee -a "$LOG"
for name in fp32 bf16; do cp $W/$name/sc4dgs/calibration.json $W/$name-calibration.json 2>/dev/null; done
cp $W/fp32/sc4dgs/tracks.npz $OUT/ 2>/dev/null
tar czf "$OUT/davis.tgz" -C $W renders fp32-eval.json bf16-eval.json render.log export.log fp32-calibration.json \
  bf16-calibration.json 2>/dev/null
wait
echo done | tee -a "$LOG"
