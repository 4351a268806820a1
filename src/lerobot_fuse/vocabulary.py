"""The names every part of the project shares: modalities, modal commands and their indices, data keys.

Built on LeRobot's key constants (`lerobot.utils.constants`), so the schema of DESIGN section 3 is
spelled in one place. The policy, the language table, the converter and the simulator import it.
"""

from __future__ import annotations

from itertools import combinations

from lerobot.utils.constants import OBS_IMAGES, OBS_LANGUAGE, OBS_PREFIX, OBS_STATE

# --- modalities ---------------------------------------------------------------------------------
VISUAL, TACTILE, AUDIO = "visual", "tactile", "audio"
MODALITIES: tuple[str, ...] = (VISUAL, TACTILE, AUDIO)
# The sensors FuSe adds to a vision-language backbone (those that may be optional).
SENSORS: tuple[str, ...] = (TACTILE, AUDIO)

# --- modal commands (DESIGN section 2) ----------------------------------------------------------
SIMPLE = "simple"
# Command order used everywhere: index 1 is unused (always the empty command).
COMMAND_ORDER: tuple[str, ...] = (
    SIMPLE,
    "",
    VISUAL,
    TACTILE,
    AUDIO,
    f"{VISUAL},{TACTILE}",
    f"{VISUAL},{AUDIO}",
    f"{TACTILE},{AUDIO}",
    f"{VISUAL},{TACTILE},{AUDIO}",
)
NUM_COMMANDS = len(COMMAND_ORDER)
SIMPLE_COMMAND = COMMAND_ORDER.index(SIMPLE)
# Index of the command that names exactly this set of modalities.
COMMAND_INDEX: dict[frozenset[str], int] = {
    frozenset(name.split(",")): i for i, name in enumerate(COMMAND_ORDER) if name and name != SIMPLE
}
# The 7 non-empty sensor combinations, in command order (the generative loss's passes).
COMBINATIONS: tuple[frozenset[str], ...] = tuple(
    sorted(
        (frozenset(c) for n in range(1, len(MODALITIES) + 1) for c in combinations(MODALITIES, n)),
        key=lambda c: COMMAND_INDEX[c],
    )
)
NUM_COMBINATIONS = len(COMBINATIONS)
# The 8 instruction types of the contrastive loss: every command but the unused one.
CONTRASTIVE_COMMANDS: tuple[int, ...] = tuple(i for i, name in enumerate(COMMAND_ORDER) if name)

# --- data keys (DESIGN section 3) ---------------------------------------------------------------
CAMERA_PRIMARY = f"{OBS_IMAGES}.primary"
CAMERA_WRIST = f"{OBS_IMAGES}.wrist"
OBS_TACTILE = f"{OBS_PREFIX}tactile"
TACTILE_LEFT = f"{OBS_TACTILE}.left"
TACTILE_RIGHT = f"{OBS_TACTILE}.right"
TACTILE_KEYS: tuple[str, ...] = (TACTILE_LEFT, TACTILE_RIGHT)
BACKGROUND_SUFFIX = "_background"
OBS_AUDIO = f"{OBS_PREFIX}audio"
AUDIO_WAVEFORM = f"{OBS_AUDIO}.waveform"
AUDIO_MEL = f"{OBS_AUDIO}.mel"
AUDIO_VALID = f"{OBS_AUDIO}.valid"
OBS_IMU = f"{OBS_PREFIX}imu"
STATE = OBS_STATE

# Keys the FuSe language step adds to a training batch (the modal commands for the auxiliary losses).
COMMAND_TOKENS = f"{OBS_LANGUAGE}.fuse_command_tokens"
COMMAND_MASK = f"{OBS_LANGUAGE}.fuse_command_attention_mask"
COMMAND_VALID = f"{OBS_LANGUAGE}.fuse_command_valid"
COMMAND_INDEX_KEY = f"{OBS_LANGUAGE}.fuse_instruction_index"


def background_key(tactile_key: str) -> str:
    """The no-contact frame's key of a tactile key (``observation.tactile.left_background``)."""
    return f"{tactile_key}{BACKGROUND_SUFFIX}"
