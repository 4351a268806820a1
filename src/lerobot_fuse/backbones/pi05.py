"""pi05 as a FuSe backbone: PaliGemma prefix (cameras, prompt with the state, new sensors) + action expert.

pi05's own layout, kept: the normalised state is discretised into the prompt text by LeRobot's
`Pi05PrepareStateTokenizerProcessorStep` (after normalisation, with quantiles), the action suffix is one
bidirectional block, and the flow-matching time enters the expert through adaRMS. The auxiliary passes
have no language, so the readouts see no state here. Shared parts live in `paligemma.py`.
"""

from __future__ import annotations

from lerobot.policies.pi05.configuration_pi05 import PI05Config
from lerobot.policies.pi05.modeling_pi05 import PI05Policy, PI05Pytorch
from torch import Tensor, nn

from lerobot_fuse.backbones.base import Observation
from lerobot_fuse.backbones.paligemma import (
    PaliGemmaBackbone,
    PaliGemmaSizes,
    SizedPaliGemmaWithExpert,
    SizedPolicyMixin,
)


class SizedPI05Pytorch(PI05Pytorch):
    """LeRobot's `PI05Pytorch` at `PaliGemmaSizes` (same attributes and methods; only the sizes differ)."""

    def __init__(self, config: PI05Config, sizes: PaliGemmaSizes, rtc_processor=None):
        nn.Module.__init__(self)
        self.config = config
        self.rtc_processor = rtc_processor
        self.paligemma_with_expert = SizedPaliGemmaWithExpert(
            sizes,
            use_adarms=(False, True),
            precision=config.dtype,
            image_size=config.image_resolution[0],
            freeze_vision_encoder=config.freeze_vision_encoder,
            train_expert_only=config.train_expert_only,
        )
        width = sizes.expert_width
        self.action_in_proj = nn.Linear(config.max_action_dim, width)
        self.action_out_proj = nn.Linear(width, config.max_action_dim)
        self.time_mlp_in = nn.Linear(width, width)
        self.time_mlp_out = nn.Linear(width, width)
        self.gradient_checkpointing_enabled = False


class SizedPI05Policy(SizedPolicyMixin, PI05Policy):
    """`PI05Policy` that also loads and saves checkpoints of `PaliGemmaSizes` (tiny test models)."""

    sized_core_class = SizedPI05Pytorch


class PI05Backbone(PaliGemmaBackbone):
    """FuSe's view of pi05."""

    config_class = PI05Config
    core_class = PI05Pytorch
    sized_core_class = SizedPI05Pytorch
    policy_class = SizedPI05Policy

    @classmethod
    def processor_steps(cls, fuse_config, tokenizer_name: str) -> tuple[list, list]:
        from lerobot.policies.pi05.processor_pi05 import Pi05PrepareStateTokenizerProcessorStep
        from lerobot.processor import TokenizerProcessorStep

        config, _ = cls.policy_config_for(fuse_config)
        tokenize = TokenizerProcessorStep(
            tokenizer_name=tokenizer_name,
            max_length=fuse_config.tokenizer_max_length,
            padding_side="right",
            padding="max_length",
        )
        return [], [Pi05PrepareStateTokenizerProcessorStep(max_state_dim=config.max_state_dim), tokenize]

    def embed_suffix(self, observation: Observation, noisy_actions: Tensor, time: Tensor):
        return self.core.embed_suffix(noisy_actions, time)

    def denoise_step(self, observation: Observation, prefix_visible: Tensor, cache, x_t: Tensor, t: Tensor):
        return self.core.denoise_step(
            prefix_pad_masks=prefix_visible, past_key_values=cache, x_t=x_t, timestep=t
        )


def make_tiny_pi05(out_dir, size: str = "tiny", seed: int = 0, cameras=("primary",), state_dim: int = 8):
    """A random pi05 checkpoint (see `paligemma.write_tiny_checkpoint`)."""
    from lerobot_fuse.backbones.paligemma import write_tiny_checkpoint

    return write_tiny_checkpoint(SizedPI05Policy, PI05Config, out_dir, size, seed, tuple(cameras), state_dim)
