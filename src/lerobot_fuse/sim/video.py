"""Pictures of expert episodes: every sensor side by side, written as a GIF or an MP4."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_fuse.sim.env import FPS, FuseSimEnv
from lerobot_fuse.sim.expert import ScriptedExpert
from lerobot_fuse.sim.rendering import compose_frame

ANIMATION_SUFFIXES = (".gif", ".mp4")


def render_episode(task: str, seed: int = 0, tile: int = 128, **env_kwargs) -> tuple[list[np.ndarray], dict]:
    """Runs one expert episode and returns its composite frames (one per observation) and final info.

    Args:
        task: The simulator task.
        seed: Episode seed.
        tile: Side in pixels of each sensor tile of the composite.
        **env_kwargs: Further `FuseSimEnv` arguments.
    """
    env = FuseSimEnv(task=task, **env_kwargs)
    expert = ScriptedExpert(seed=seed)
    observation, info = env.reset(seed=seed)
    expert.reset(env, seed=seed)
    frames = [compose_frame(observation, env.task_description, tile)]
    terminated = truncated = False
    while not (terminated or truncated):
        observation, _, terminated, truncated, info = env.step(expert.act(observation))
        frames.append(compose_frame(observation, env.task_description, tile))
    return frames, info


def write_animation(frames: list[np.ndarray], path: str | Path, fps: int = FPS) -> Path:
    """Writes RGB frames to `path`: a looping GIF for ".gif", an H.264 MP4 for ".mp4".

    Raises:
        ValueError: For another suffix or no frames.
    """
    path = Path(path)
    if path.suffix.lower() not in ANIMATION_SUFFIXES:
        raise ValueError(
            f"write_animation: 'path' must end in one of {ANIMATION_SUFFIXES}, found {path.name!r}"
        )
    if not frames:
        raise ValueError("write_animation: 'frames' is empty")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        return path
    import av

    height, width = frames[0].shape[:2]
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream("h264", rate=fps)
        stream.width, stream.height = width - width % 2, height - height % 2
        stream.pix_fmt = "yuv420p"
        for frame in frames:
            even = np.ascontiguousarray(frame[: stream.height, : stream.width])
            for packet in stream.encode(av.VideoFrame.from_ndarray(even, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path
