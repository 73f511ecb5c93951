# ns-train sc4dgs: the default preset, for DAVIS-like short clips.
# `config` holds fields of nerfstudio's TrainerConfig, nested as on the command line
# (pipeline.model.deformation_warmup_steps is --pipeline.model.deformation-warmup-steps), applied over
# sc4dgs_ns.ns.method.sc4dgs_trainer_config (splatfacto's trainer, optimizers and model defaults).
method: sc4dgs
description: "SC-4DGS: self-calibrating 4D Gaussian splatting from a casual monocular video (short clips)."
data: DAVIS-like short clips (50-100 frames)
config:
  max_num_iterations: 20000
  pipeline:
    model:
      deformation_warmup_steps: 1000
