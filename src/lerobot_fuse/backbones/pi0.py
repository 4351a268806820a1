"""pi0 as a FuSe backbone: PaliGemma prefix (cameras, language, new sensors) + flow-matching action expert.

pi0's own layout, kept: the state is the first token of the action suffix (its own block: it sees the
prefix and itself), and the action tokens form one bidirectional block after it. Everything shared with
pi05 (the prefix, the trunk calls, sized models) lives in `paligemma.py`.
"""

from __future__ import annotations

from lerobot.policies.common.vla_utils import pad_vector
from lerobot.policies.pi0.configuration_pi0 import PI0Config
from lerobot.policies.pi0.modeling_pi0 import PI0Policy, PI0Pytorch
from lerobot.utils.constants import OBS_STATE
from torch import Tensor, nn

from lerobot_fuse.backbones.base import Observation
from lerobot_fuse.backbones.paligemma import (
    PaliGemmaBackbone,
    PaliGemmaSizes,
    SizedPaliGemmaWithExpert,
    SizedPolicyMixin,
)


class SizedPI0Pytorch(PI0Pytorch):
    """LeRobot's `PI0Pytorch` at `PaliGemmaSizes` (same attributes and methods; only the sizes differ)."""

    def __init__(self, config: PI0Config, sizes: PaliGemmaSizes, rtc_processor=None):
        nn.Module.__init__(self)
        self.config = config
        self.rtc_processor = rtc_processor
        self.paligemma_with_expert = SizedPaliGemmaWithExpert(
            sizes,
            use_adarms=(False, False),
            precision=config.dtype,
            image_size=config.image_resolution[0],
            freeze_vision_encoder=config.freeze_vision_encoder,
            train_expert_only=config.train_expert_only,
        )
        width = sizes.expert_width
        self.action_in_proj = nn.Linear(config.max_action_dim, width)
        self.action_out_proj = nn.Linear(width, config.max_action_dim)
        self.state_proj = nn.Linear(config.max_state_dim, width)
        self.action_time_mlp_in = nn.Linear(2 * width, width)
        self.action_time_mlp_out = nn.Linear(width, width)
        self.gradient_checkpointing_enabled = False


class SizedPI0Policy(SizedPolicyMixin, PI0Policy):
    """`PI0Policy` that also loads and saves checkpoints of `PaliGemmaSizes` (tiny test models)."""

    sized_core_class = SizedPI0Pytorch


class PI0Backbone(PaliGemmaBackbone):
    """FuSe's view of pi0."""

    config_class = PI0Config
    core_class = PI0Pytorch
    sized_core_class = SizedPI0Pytorch
    policy_class = SizedPI0Policy

    @classmethod
    def processor_steps(cls, fuse_config, tokenizer_name: str) -> tuple[list, list]:
        from lerobot.policies.pi0.processor_pi0 import Pi0NewLineProcessor
        from lerobot.processor import TokenizerProcessorStep

        tokenize = TokenizerProcessorStep(
            tokenizer_name=tokenizer_name,
            max_length=fuse_config.tokenizer_max_length,
            padding_side="right",
            padding="max_length",
        )
        return [Pi0NewLineProcessor(), tokenize], []

    def action_inputs(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        state = batch[OBS_STATE]
        state = state[:, -1] if state.ndim == 3 else state
        return {"state": pad_vector(state, self.policy_config.max_state_dim)}

    def embed_suffix(self, observation: Observation, noisy_actions: Tensor, time: Tensor):
        return self.core.embed_suffix(observation.action_inputs["state"], noisy_actions, time)

    def denoise_step(self, observation: Observation, prefix_visible: Tensor, cache, x_t: Tensor, t: Tensor):
        return self.core.denoise_step(
            state=observation.action_inputs["state"],
            prefix_pad_masks=prefix_visible,
            past_key_values=cache,
            x_t=x_t,
            timestep=t,
        )


def make_tiny_pi0(out_dir, size: str = "tiny", seed: int = 0, cameras=("primary",), state_dim: int = 8):
    """A random pi0 checkpoint (see `paligemma.write_tiny_checkpoint`)."""
    from lerobot_fuse.backbones.paligemma import write_tiny_checkpoint

    return write_tiny_checkpoint(SizedPI0Policy, PI0Config, out_dir, size, seed, tuple(cameras), state_dim)
