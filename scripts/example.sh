#!/usr/bin/env bash
# The built-in example: a small synthetic dynamic scene -> structural points -> self-calibrated cameras
# -> 4D Gaussians -> held-out metrics. Without a GPU it trains the sc4dgs-cpu-smoke preset for 300 steps.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH" MPLBACKEND=Agg
OUT=${SC4DGS_EXAMPLE_DIR:-example}
if .venv/bin/python -c "import torch, sys; sys.exit(not torch.cuda.is_available())"; then
  METHOD=sc4dgs; ITERS=${SC4DGS_EXAMPLE_ITERS:-7000}
else
  METHOD=sc4dgs-cpu-smoke; ITERS=${SC4DGS_EXAMPLE_ITERS:-300}  # a few minutes on a CPU; see sc4dgs_ns/configs/README.md
fi
SCENE="$OUT/orbit"

echo "== 1/4 synthetic scene (orbit preset) -> $SCENE"
sc4dgs-synth --preset orbit --width 160 --height 120 --num-frames 40 --output "$SCENE" --overwrite

echo "== 2/4 structural points + self-calibration (no poses or intrinsics given)"
sc4dgs-calibrate --data "$SCENE"
sc4dgs-eval-cameras --pred "$SCENE/sc4dgs/transforms.json" --ref "$SCENE/gt_transforms.json"

echo "== 3/4 4D Gaussians: ns-train $METHOD ($ITERS iterations)"
ns-train "$METHOD" --data "$SCENE" --output-dir "$OUT/outputs" --experiment-name orbit --timestamp example \
  --max-num-iterations "$ITERS" --vis tensorboard --viewer.quit-on-train-completion True
CONFIG="$OUT/outputs/orbit/$METHOD/example/config.yml"

echo "== 4/4 held-out frames (odd frames): ns-eval"
ns-eval --load-config "$CONFIG" --output-path "$OUT/eval.json"

cat <<MSG

Done. Results:
  scene (frames, masks, ground truth)   $SCENE/
  tracks, cameras, reports, plots       $SCENE/sc4dgs/   (tracks.png, transforms.json, calibration.json, trajectory.png)
  trained model                         $CONFIG
  held-out metrics                      $OUT/eval.json
Look at it:   .venv/bin/ns-viewer --load-config $CONFIG
MSG
