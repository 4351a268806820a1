# @package policy
# Touch only: the audio keys point at names no data set has, so FuSe builds no audio encoder and
# ignores the microphone (FuSe routes features by key).
tactile_keys: [observation.tactile.left, observation.tactile.right]
optional_sensors: []
audio_waveform_key: observation.audio.unused_waveform
audio_mel_key: observation.audio.unused_mel
audio_valid_key: observation.audio.unused_valid
