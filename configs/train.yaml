# lerobot-fuse training recipe: the paper's training defaults (FuSe, Octo/VLA variants).
#
# `lerobot-fuse train experiment=bag policy.beta=0 steps=2000` composes this file with the chosen
# config groups and overrides (Hydra syntax), decodes the result into LeRobot's TrainPipelineConfig
# with draccus and runs LeRobot's own train(); `--print-command` shows the equivalent lerobot-train.
#
# Every key below is a TrainPipelineConfig field, except `recipe`, which holds recipe-only variables
# (the backbone's location) that the groups interpolate and that are dropped before decoding.
defaults:
  - policy: fuse
  - dataset: fuse_sim
  - backbone: smolvla_base
  - sensors: all
  - model_size: paper
  - _self_
  - experiment: null

# Paper: 50k steps at batch 1024 (AdamW, wd 0.01, clip 1.0, cosine, 2k warmup, peak lr 3e-4: policy.*).
steps: 50000
batch_size: 1024
seed: 1000
num_workers: 4
log_freq: 200
save_freq: 5000
save_checkpoint: true
# Evaluation in the simulator is a separate step (lerobot-eval, or `lerobot-fuse reproduce`).
env_eval_freq: 0
use_policy_training_preset: true
output_dir: null
job_name: null
wandb:
  enable: false
