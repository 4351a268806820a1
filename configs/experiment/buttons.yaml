# @package _global_
# FuSe on the buttons task alone (fuse_sim demonstrations of buttons).
defaults:
  - override /dataset: fuse_sim_buttons
policy:
  audio_sample_rate: 8000
# Buttons carry no touch information: tactile commands are invalid here, audio ones are not.
