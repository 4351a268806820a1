# The paper's WidowX data (TFDS `digit_dataset`) converted to LeRobotDataset v3 by
# `lerobot-fuse convert widowx` (see docs/convert.md and configs/convert/widowx.yaml).
repo_id: local/digit_dataset
root: outputs/data/digit_dataset
