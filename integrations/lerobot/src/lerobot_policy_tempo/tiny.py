"""Tiny random backbones built locally, so the plugin's tests and the CPU training check never touch a model hub.

SmolVLA reads its backbone's config and processor from ``vlm_model_name``, which may be a local directory; with
``load_vlm_weights=False`` the weights are random. :func:`build_tiny_smolvlm` writes such a directory: a SmolVLM config
a few thousand times smaller than SmolVLM2-500M, and a byte-level BPE tokenizer trained in milliseconds on LIBERO-like
instructions and speed prompts (every string tokenizes, no ``<unk>``, and "0.75x" and "1.25x" give different tokens).

pi0.5 hard-codes its sizes (the Gemma variants, SigLIP's widths, PaliGemma's tokenizer name); :func:`tiny_pi05` patches
them for the duration of a ``with`` block. None of this is for real training: docs/lerobot.md has the GPU recipe.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

SPECIAL_TOKENS = ("<pad>", "<unk>", "<|im_start|>", "<end_of_utterance>", "<fake_token_around_image>", "<global-img>")
IMAGE_TOKEN = "<image>"
_OBJECTS = ("alphabet soup", "cream cheese", "salad dressing", "bbq sauce", "ketchup", "tomato sauce", "butter", "milk")
_SPEEDS = ("0.5", "0.75", "1", "1.25", "1.5", "2")


def _corpus() -> list[str]:
    lines = []
    for obj in _OBJECTS:
        for s in _SPEEDS:
            lines.append(f"Perform the task at {s}x speed. pick up the {obj} and place it in the basket\n")
            lines.append(f"Task: pick up the {obj} and place it in the basket, State: 1 2 3 4 5 6 7 8 9 0;\nAction: ")
    return lines


def build_tokenizer(vocab_size: int = 400) -> Any:
    """A byte-level BPE ``PreTrainedTokenizerFast`` with SmolVLM's special tokens as attributes."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=[*SPECIAL_TOKENS, IMAGE_TOKEN],
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(_corpus(), trainer)
    return PreTrainedTokenizerFast(
        tokenizer_object=tok,
        pad_token="<pad>",
        unk_token="<unk>",
        bos_token="<|im_start|>",
        eos_token="<end_of_utterance>",
        extra_special_tokens={
            "fake_image_token": "<fake_token_around_image>",
            "image_token": IMAGE_TOKEN,
            "global_image_token": "<global-img>",
            "end_of_utterance_token": "<end_of_utterance>",
        },
    )


def build_tiny_smolvlm(out_dir: str | Path, *, hidden: int = 64, layers: int = 2, image_size: int = 32) -> Path:
    """Write a tiny SmolVLM (config + processor + tokenizer, no weights) to ``out_dir`` and return it.

    Text model: Llama, ``hidden`` wide, ``layers`` deep, 4 heads, 2 KV heads. Vision: 32 wide, 1 layer, patches of 8
    on ``image_size`` images, pixel-shuffle 2, so each camera gives ``(image_size / 16) ** 2`` tokens.
    """
    from transformers import SmolVLMConfig, SmolVLMImageProcessor, SmolVLMProcessor, SmolVLMVideoProcessor

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tokenizer = build_tokenizer()
    image_processor = SmolVLMImageProcessor(
        do_image_splitting=False, size={"longest_edge": image_size}, max_image_size={"longest_edge": image_size}
    )
    seq_len = (image_size // 16) ** 2
    processor = SmolVLMProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        video_processor=SmolVLMVideoProcessor(),
        image_seq_len=seq_len,
    )
    processor.save_pretrained(out)
    config = SmolVLMConfig(
        text_config={
            "model_type": "llama",
            "hidden_size": hidden,
            "intermediate_size": 2 * hidden,
            "num_hidden_layers": layers,
            "num_attention_heads": 4,
            "num_key_value_heads": 2,
            "vocab_size": len(tokenizer),
            "max_position_embeddings": 512,
        },
        vision_config={
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "image_size": image_size,
            "patch_size": 8,
        },
        scale_factor=2,
        image_token_id=tokenizer.convert_tokens_to_ids(IMAGE_TOKEN),
    )
    config.save_pretrained(out)
    return out


def tiny_smolvla_kwargs(backbone: str | Path, image_size: int = 32) -> dict[str, Any]:
    """Config fields that make ``smolvla`` / ``smolvla_tempo`` tiny on the :func:`build_tiny_smolvlm` backbone."""
    return {
        "vlm_model_name": str(backbone),
        "load_vlm_weights": False,
        "resize_imgs_with_padding": (image_size, image_size),
        "num_vlm_layers": 2,
        "num_expert_layers": -1,
        "self_attn_every_n_layers": 2,
        "expert_width_multiplier": 0.5,
        "chunk_size": 10,
        "n_action_steps": 10,
        "max_state_dim": 64,
        "max_action_dim": 8,
        "tokenizer_max_length": 64,
        "num_steps": 3,
        "device": "cpu",
        "push_to_hub": False,
    }


@contextlib.contextmanager
def tiny_pi05(tokenizer_dir: str | Path) -> Iterator[dict[str, Any]]:
    """Inside the block, pi0.5 builds a tiny random PaliGemma + Gemma expert; yields the config fields that go with it
    (including ``tokenizer_name``: a local tokenizer written to ``tokenizer_dir``).

    Patches (undone on exit): the two Gemma variants (width 64 / 32, depth 2, 8 heads as pi0.5 assumes, head dim 16)
    and SigLIP's sizes (PaliGemma's default is 27 layers of width 1152 and pi0.5 pins an MLP of 4304 and a projection
    to 2048). About 41 M parameters, nearly all in the 257152-token embeddings pi0.5 also hard-codes.
    """
    from lerobot.policies.pi05 import modeling_pi05

    tokenizer_dir = Path(tokenizer_dir)
    if not (tokenizer_dir / "tokenizer.json").is_file():
        tokenizer_dir.mkdir(parents=True, exist_ok=True)
        build_tokenizer().save_pretrained(tokenizer_dir)

    widths = {"gemma_2b": 64, "gemma_300m": 32}

    def gemma_config(variant: str) -> Any:
        if variant not in widths:
            raise ValueError(f"unknown variant {variant!r}")
        w = widths[variant]
        return modeling_pi05.GemmaConfig(width=w, depth=2, mlp_dim=2 * w, num_heads=8, num_kv_heads=1, head_dim=16)

    real_paligemma = modeling_pi05.PaliGemmaForConditionalGenerationWithPiGemma

    def paligemma(config: Any) -> Any:
        vision = config.vision_config  # pi0.5 has just pinned intermediate 4304 and projection 2048 on it
        vision.hidden_size, vision.intermediate_size, vision.num_hidden_layers = 32, 64, 1
        vision.num_attention_heads, vision.patch_size = 2, 8
        vision.projection_dim = config.text_config.hidden_size
        return real_paligemma(config=config)

    saved = (modeling_pi05.get_gemma_config, real_paligemma)
    modeling_pi05.get_gemma_config = gemma_config
    modeling_pi05.PaliGemmaForConditionalGenerationWithPiGemma = paligemma
    try:
        yield {
            "tokenizer_name": str(tokenizer_dir),
            "image_resolution": (32, 32),
            "chunk_size": 10,
            "n_action_steps": 10,
            "max_state_dim": 64,
            "max_action_dim": 8,
            "tokenizer_max_length": 96,
            "num_inference_steps": 3,
            "dtype": "float32",
            "device": "cpu",
            "push_to_hub": False,
        }
    finally:
        modeling_pi05.get_gemma_config, modeling_pi05.PaliGemmaForConditionalGenerationWithPiGemma = saved


#: LeRobot's LIBERO features (its datasets and ``lerobot-eval --env.type=libero``): two cameras, an 8-dim state (eef
#: position, axis-angle, the two finger joints), the 7-dim OSC_POSE delta action.
def libero_features(image_size: int = 32) -> tuple[dict[str, Any], dict[str, Any]]:
    """(input_features, output_features) in LeRobot's LIBERO naming, cameras at ``image_size``."""
    from lerobot.configs import FeatureType, PolicyFeature

    inputs = {
        "observation.state": PolicyFeature(FeatureType.STATE, (8,)),
        "observation.images.image": PolicyFeature(FeatureType.VISUAL, (3, image_size, image_size)),
        "observation.images.image2": PolicyFeature(FeatureType.VISUAL, (3, image_size, image_size)),
    }
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (7,))}


def write_tiny_checkpoint(
    out_dir: str | Path,
    *,
    policy_type: str = "smolvla_tempo",
    conditioning: str = "text",
    speeds: tuple[float, ...] = (0.5, 0.75, 1.0, 1.25, 1.5),
    out_of_range: str = "error",
    image_size: int = 32,
    seed: int = 0,
) -> Path:
    """A random tiny SmolVLA checkpoint in LeRobot's LIBERO features, laid out as ``lerobot-train`` saves one
    (``config.json``, ``model.safetensors``, ``policy_preprocessor.json`` / ``policy_postprocessor.json`` with their
    normalization state): what ``tempovla serve --lerobot`` loads. Its backbone lives in ``out_dir/backbone``.

    Args:
        policy_type: ``smolvla_tempo`` (a speed input) or ``smolvla`` (upstream, 1x only).
        conditioning, speeds, out_of_range: the tempo policy's scheme, training speeds and rule for a speed outside
            them (``error`` or ``clamp``).
        image_size: the cameras' (square) size.
        seed: the random weights' seed.
    """
    import torch

    out = Path(out_dir)
    backbone = build_tiny_smolvlm(out / "backbone", image_size=image_size)
    inputs, outputs = libero_features(image_size)
    kw = {**tiny_smolvla_kwargs(backbone, image_size), "input_features": inputs, "output_features": outputs}
    # Normalization statistics of the state and action (LIBERO-like scales); cameras are not normalized by SmolVLA.
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.full((8,), 0.5)},
        "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.5)},
    }
    torch.manual_seed(seed)
    if policy_type == "smolvla_tempo":
        from lerobot_policy_tempo.configuration_smolvla_tempo import SmolVLATempoConfig
        from lerobot_policy_tempo.modeling_smolvla_tempo import SmolVLATempoPolicy
        from lerobot_policy_tempo.processor_smolvla_tempo import make_smolvla_tempo_pre_post_processors

        config = SmolVLATempoConfig(conditioning=conditioning, speeds=list(speeds), out_of_range=out_of_range, **kw)
        policy = SmolVLATempoPolicy(config)
        pre, post = make_smolvla_tempo_pre_post_processors(config, stats)
    elif policy_type == "smolvla":
        from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
        from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
        from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors

        config = SmolVLAConfig(**kw)
        policy = SmolVLAPolicy(config)
        pre, post = make_smolvla_pre_post_processors(config, stats)
    else:
        raise ValueError(f"policy_type must be smolvla_tempo or smolvla, got {policy_type!r}")
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m lerobot_policy_tempo.tiny OUT [--policy-type smolvla|smolvla_tempo] [--conditioning C]``."""
    import argparse

    p = argparse.ArgumentParser(description="write a tiny random SmolVLA checkpoint in LeRobot's LIBERO features")
    p.add_argument("out", help="checkpoint directory to write")
    p.add_argument("--policy-type", default="smolvla_tempo", help="smolvla_tempo (default) or smolvla")
    p.add_argument("--conditioning", default="text", help="text (default), modulation or soft_prompt")
    p.add_argument("--image-size", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    path = write_tiny_checkpoint(
        args.out,
        policy_type=args.policy_type,
        conditioning=args.conditioning,
        image_size=args.image_size,
        seed=args.seed,
    )
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
