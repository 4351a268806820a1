# @package policy
# Tactile always, audio where the data has a microphone (`observation.audio.valid`; the WidowX data's
# `has_mic`): frames without one run with the audio tokens masked out through attention.
tactile_keys: [observation.tactile.left, observation.tactile.right]
optional_sensors: [audio]
