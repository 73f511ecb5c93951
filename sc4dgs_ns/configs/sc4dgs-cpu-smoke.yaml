# ns-train sc4dgs-cpu-smoke: a few hundred CPU steps on a tiny scene (tests, `make example`, quick checks).
# Fields as in sc4dgs.yaml. Full resolution from the start, refinement every 50 steps, a small MLP with a higher
# learning rate (a few hundred steps would barely move it otherwise), TensorBoard instead of the viewer, no
# periodic evaluation or checkpoint.
method: sc4dgs-cpu-smoke
description: "SC-4DGS smoke preset: a few hundred steps on the CPU for tiny scenes."
data: tiny scenes on a CPU (tests, quick checks)
config:
  max_num_iterations: 300
  steps_per_eval_image: 1000
  steps_per_eval_all_images: 100000
  steps_per_save: 100000
  vis: tensorboard
  logging:
    steps_per_log: 10
  machine:
    device_type: cpu
  optimizers:
    deformation:
      optimizer:
        lr: 3.0e-3
      scheduler:
        lr_final: 3.0e-4
  pipeline:
    model:
      deformation:
        depth: 4
        width: 64
        skips: [2]
      deformation_warmup_steps: 100
      warmup_length: 50
      refine_every: 50
      num_downscales: 0
      sh_degree: 1
      sh_degree_interval: 100
      background_color: black
