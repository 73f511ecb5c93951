#!/usr/bin/env bash
# Is the DAVIS training step host-bound, and does compiling the deformation (encodings + MLP) pay there? One GPU
# (H100/H200; carry .whl and .gpu). bench/diagnose_training.py trains the sc4dgs preset on bmx-trees (the carried
# CPU calibration) for STEPS steps once per setting, one after the other (never side by side, so the host is not
# shared), and times 20 unprofiled steps before PROFILE_AT (then a torch.profiler and a cProfile window). Settings:
# fp32 (the default) and `deformation.compile True`. Logs and tables under $OUT/<setting>/.
export PYTHONUNBUFFERED=1
LOG=$OUT/main.log
source bench/gpu_setup.sh > /tmp/setup.log 2>&1 || { tail -20 /tmp/setup.log | tee -a "$LOG"; exit 1; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG"
D=.gpu/data/davis-bmx-trees W=/tmp/job6
rm -rf $W; mkdir -p $W
cp -r $D $W/davis
run() {  # name, model overrides...
  local name=$1; shift
  mkdir -p $OUT/$name
  local t0=$(date +%s)
  timeout ${RUN_LIMIT_S:-170} python3 bench/diagnose_training.py --data $W/davis --method sc4dgs --steps ${STEPS:-1900} \
    --log-every 100000 --check-every 1000000 --profile-at ${PROFILE_AT:-1830} --profile-steps 20 \
    --output $OUT/$name/diag.json --run-dir $W/runs-$name "$@" > "$OUT/$name/diag.log" 2>&1
  echo "$name: rc $? after $(( $(date +%s) - t0 )) s" | tee -a "$LOG"
  grep "profile from step" "$OUT/$name/diag.log" | cut -c1-300 | tee -a "$LOG"
}
run fp32
run compile --model-overrides deformation.compile True
echo done | tee -a "$LOG"
