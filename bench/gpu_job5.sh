#!/usr/bin/env bash
# The CUDA tests, then where a DAVIS training step's time goes, in one job on one GPU (H100/H200; carry .whl and
# .gpu). First bench/gpu_tests.sh (every `cuda` test, the DAVIS end-to-end one included); then
# bench/diagnose_training.py trains the sc4dgs preset on bmx-trees (the carried CPU calibration) for
# PROFILE_STEPS_TOTAL steps and profiles 20 iterations from each of several steps (before the deformation starts,
# after, at full resolution, late), away from the every-100-steps evaluations and densifications; its JSON and
# operator tables and cProfile tables go to $OUT/profile/. Logs under $OUT as it goes.
export PYTHONUNBUFFERED=1
LOG=$OUT/main.log
source bench/gpu_setup.sh > /tmp/setup.log 2>&1 || { tail -20 /tmp/setup.log | tee -a "$LOG"; exit 1; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG"
nvidia-smi --query-gpu=timestamp,memory.used,utilization.gpu --format=csv,noheader -l 5 > "$OUT/gpu-usage.log" &
D=.gpu/data/davis-bmx-trees W=/tmp/job5
rm -rf $W; mkdir -p $W $OUT/profile
cp -r $D $W/davis
timeout ${TESTS_LIMIT_S:-270} bash bench/gpu_tests.sh > "$OUT/cuda_tests.log" 2>&1
echo "cuda tests rc $?" | tee -a "$LOG"
tail -15 "$OUT/cuda_tests.log" >> "$LOG"
t0=$(date +%s)
timeout ${PROFILE_LIMIT_S:-280} python3 bench/diagnose_training.py --data $W/davis --method sc4dgs \
  --steps ${PROFILE_STEPS_TOTAL:-6400} --log-every 400 --check-every 1000000 \
  --profile-at ${PROFILE_AT:-930 2630 3630 5030 6230} --profile-steps 20 \
  --output $OUT/profile/diag.json --run-dir $W/runs > "$OUT/profile/diag.log" 2>&1
echo "diagnose_training rc $? after $(( $(date +%s) - t0 )) s" | tee -a "$LOG"
grep "profile from step" "$OUT/profile/diag.log" | cut -c1-400 | tee -a "$LOG"
echo done | tee -a "$LOG"
