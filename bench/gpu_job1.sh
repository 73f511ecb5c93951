#!/usr/bin/env bash
# GPU session 1 (bare H100/H200, carry .whl and .gpu): set-up, CUDA tests, five diagnostic DAVIS trainings in
# parallel (sc4dgs preset / without its non-finite gradient guard / without deformation / cpu-smoke preset on CUDA / bf16 MLP), then training-step throughput
# alone on the GPU and ns-eval of the preset run. Logs under $OUT (at most 8 files come back).
export PYTHONUNBUFFERED=1
LOG=$OUT/main.log
source bench/gpu_setup.sh > /tmp/setup.log 2>&1 || { tail -20 /tmp/setup.log | tee -a "$LOG"; exit 1; }
tail -3 /tmp/setup.log | tee -a "$LOG"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG"
python3 -c "import numpy, torch, cv2; print('numpy', numpy.__version__, 'torch', torch.__version__, 'cv2', cv2.__version__)" | tee -a "$LOG"
{ echo "ffmpeg: $(command -v ffmpeg || echo missing)"; python3 -c "import imageio_ffmpeg; print(imageio_ffmpeg.get_ffmpeg_exe())" 2>&1 | tail -1; } | tee -a "$LOG"
D=.gpu/data/davis-bmx-trees
diag() {  # name, method, steps, extra args
  timeout 230 python3 bench/diagnose_training.py --data /tmp/davis-$1 --method $2 \
    --steps $3 --log-every 200 --output /tmp/diag-$1.json --run-dir /tmp/runs-$1 --device cuda "${@:4}" \
    > "$OUT/diag-$1.log" 2>&1
}
for n in default noguard static smoke bf16; do rm -rf /tmp/davis-$n /tmp/runs-$n; cp -r $D /tmp/davis-$n; done  # with its calibration cache (sc4dgs/)
diag default sc4dgs 4000 &
diag noguard sc4dgs 4000 --model-overrides guard_nonfinite_gradients False &
diag static sc4dgs 4000 --model-overrides use_deformation False &
diag smoke sc4dgs-cpu-smoke 1500 &
diag bf16 sc4dgs 4000 --model-overrides deformation.mixed_precision True &
timeout 230 bash bench/gpu_tests.sh > "$OUT/cuda_tests.log" 2>&1; echo "cuda tests rc $?" | tee -a "$LOG"
tail -25 "$OUT/cuda_tests.log" >> "$LOG"
wait
for n in default noguard static smoke bf16; do echo "== $n"; grep -a "step=\|first non-finite\|Error\|error" "$OUT/diag-$n.log" | tail -30; done >> "$LOG"
timeout 170 python3 bench/bench_train_step.py --steps 30 >> "$LOG" 2>&1
cfg=$(ls /tmp/runs-default/*/sc4dgs/*/config.yml 2>/dev/null | head -1)
[ -n "$cfg" ] && timeout 60 ns-eval --load-config "$cfg" --output-path /tmp/eval-default.json >> "$LOG" 2>&1
tar czf "$OUT/diag.tgz" /tmp/diag-*.json /tmp/eval-default.json 2>/dev/null
echo done | tee -a "$LOG"
