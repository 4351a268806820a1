# @package policy
# Both new sensors, required in every frame: two DIGIT tactile images (with their no-contact
# backgrounds) and the microphone's trailing 1 s window.
tactile_keys: [observation.tactile.left, observation.tactile.right]
optional_sensors: []
