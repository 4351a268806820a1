"""The video decoder, chosen once and quietly.

LeRobot prefers torchcodec and falls back to pyav when torchcodec cannot load FFmpeg, but its warning
carries torchcodec's whole loading error (one traceback per FFmpeg version tried), and every process
that builds a data set config prints it again. Importing `lerobot_fuse` installs a filter on LeRobot's
logger that turns that warning into one line, once per process; LeRobot's choice itself is unchanged.
"""

from __future__ import annotations

import logging
from functools import lru_cache

LEROBOT_IMPORT_LOGGER = "lerobot.utils.import_utils"
FALLBACK_LINE = (
    "Video decoding uses pyav: torchcodec is installed but cannot load the FFmpeg libraries. For the "
    "faster torchcodec decoder install FFmpeg's shared libraries (versions 4 to 7, e.g. `apt install "
    "ffmpeg` or `conda install ffmpeg`)."
)


class _TorchcodecFallbackFilter(logging.Filter):
    """Replaces LeRobot's multi-traceback torchcodec warning by `FALLBACK_LINE`, the first time only."""

    def __init__(self) -> None:
        super().__init__()
        self.reported = False

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "torchcodec" not in message or "cannot be loaded" not in message:
            return True
        if self.reported:
            return False
        self.reported = True
        record.msg, record.args = FALLBACK_LINE, ()
        return True


def install_quiet_fallback() -> None:
    """Installs the filter on LeRobot's import-utilities logger (idempotent)."""
    logger = logging.getLogger(LEROBOT_IMPORT_LOGGER)
    if not any(isinstance(f, _TorchcodecFallbackFilter) for f in logger.filters):
        logger.addFilter(_TorchcodecFallbackFilter())


@lru_cache(maxsize=1)
def video_backend() -> str:
    """LeRobot's default video backend for this machine ("torchcodec" or "pyav"), decided once."""
    from lerobot.utils.import_utils import get_safe_default_video_backend

    install_quiet_fallback()
    return get_safe_default_video_backend()
