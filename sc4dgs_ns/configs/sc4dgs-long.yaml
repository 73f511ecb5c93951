# ns-train sc4dgs-long: long monocular videos (the NeRF-DS / nerfies / HyperNeRF captures have hundreds of frames).
# Fields as in sc4dgs.yaml: a 40k-step schedule with Deformable-3DGS's 3k-step static warm-up, densification to 20k.
method: sc4dgs-long
description: "SC-4DGS for long monocular videos (hundreds of frames): longer schedule and warm-up."
data: NeRF-DS / nerfies and other long videos (hundreds of frames)
config:
  max_num_iterations: 40000
  pipeline:
    model:
      deformation_warmup_steps: 3000
      stop_split_at: 20000
