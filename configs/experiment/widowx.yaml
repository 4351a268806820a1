# @package _global_
# The paper's setting: FuSe on the converted WidowX data (tabletop, bag, buttons; 5 Hz) from the
# published SmolVLA, paper-size encoders; some trajectories have no microphone (has_mic).
defaults:
  - override /dataset: widowx
  - override /backbone: smolvla_base
  - override /sensors: optional_audio
  - override /model_size: paper
