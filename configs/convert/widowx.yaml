# Mapping of the WidowX FuSe data set (TFDS/RLDS build `digit_dataset`) onto the LeRobotDataset v3
# schema of DESIGN section 3. Composed with Hydra by `lerobot-fuse convert widowx`; every value can be
# overridden on the command line with Hydra override syntax, e.g.
#   features.tactile_left.source=steps/observation/tactile_l   (a build with other key names)
#   ~features.imu                                                (drop an entry)
#   +features.thermal={source: steps/observation/thermal, target: observation.thermal}  (add a sensor)
#   audio.sample_rate=16000   tactile_storage=video
# A `source` path that the build's features.json lacks makes its entry absent (listed in the summary);
# an entry marked `required: true` that is absent is an error.

fps: 5
robot_type: widowx

# How tactile frames (and their backgrounds) are stored: "image" (lossless PNG inside the parquet
# files, the default: background subtraction amplifies codec noise) or "video".
tactile_storage: image
# How the cameras are stored: "video" (default) or "image".
camera_storage: video

features:
  primary:
    source: steps/observation/image_0
    target: observation.images.primary
    type: camera
  wrist:
    source: steps/observation/image_1
    target: observation.images.wrist
    type: camera
  tactile_left:
    source: steps/observation/digit_0
    target: observation.tactile.left
    type: tactile
  tactile_right:
    source: steps/observation/digit_1
    target: observation.tactile.right
    type: tactile
  tactile_left_background:
    source: steps/observation/digit_0_background
    target: observation.tactile.left_background
    type: tactile
    # When the build has no background frames: the first frame of this entry's episode.
    fallback_first_frame_of: tactile_left
  tactile_right_background:
    source: steps/observation/digit_1_background
    target: observation.tactile.right_background
    type: tactile
    fallback_first_frame_of: tactile_right
  mel:
    source: steps/observation/mel_spectro
    target: observation.audio.mel
    type: float
  waveform:
    source: steps/observation/mic
    target: observation.audio.waveform
    type: waveform
  state:
    source: steps/observation/state
    target: observation.state
    type: float
  imu:
    source: steps/observation/imu
    target: observation.imu
    type: float
  action:
    source: steps/action
    target: action
    type: float
    required: true

audio:
  # Sample rate of the raw microphone samples (`waveform` entry); recorded in the feature's info.
  sample_rate: 44100
  # Length of the trailing window stored per frame, in seconds (DESIGN: the most recent 1 s).
  window_s: 1.0
  # Episode-level flag "microphone present" -> observation.audio.valid.
  valid_source: episode_metadata/has_mic
  valid_target: observation.audio.valid

language:
  # The simple instruction of each step -> `task`.
  instruction: steps/language_instruction
  # The 9 templated commands and their rephrasings, when the build carries them ({i}: command index
  # in DESIGN section 2's order, {j}: rephrasing index, counted up from 0 until a key is missing).
  commands: "steps/all_lang_{i}"
  rephrasings: "steps/rephrased_{i}_{j}"
  # YAML/JSON file: simple instruction -> {name, visual, tactile, audio} or {button, sound}; used when
  # the build carries no commands. Instructions it lacks get only their simple command.
  attributes: null
  # Fill rephrasings from the project's own table when the source has none.
  generate_rephrasings: true

# Source features that are RLDS bookkeeping, not converted; listed as "ignored" in the summary.
ignore:
  - steps/is_first
  - steps/is_last
  - steps/is_terminal
  - steps/reward
  - steps/discount
  - episode_metadata/file_path
