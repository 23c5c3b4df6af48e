"""Camera encoders trained from scratch on a CPU, and the random-shift augmentation they train with.

Two encoders, chosen by :attr:`~tempovla.policy.config.ModelConfig.image_encoder` and shared by every camera (each
camera adds its own learned embedding in the policy):

``cnn``     four strided convolutions to a 4 x 4 grid of ``d``-wide tokens (16 tokens a camera).
``resnet``  the encoder robomimic and Diffusion Policy use for manipulation, scaled to 2 cores: a ResNet of basic
            blocks with GroupNorm (batch statistics are noisy at the batch sizes a CPU affords, and a policy runs one
            image at a time), then a spatial softmax that turns each of K feature maps into the expected image
            position of its activation (a keypoint); each keypoint becomes a token, with one token of the
            average-pooled features for appearance (K + 1 tokens a camera).

Images arrive as uint8 ``(B, H, W, 3)`` at the camera's resolution. ``encoder_size`` (``resnet`` only) is the side the
encoder sees: the camera is area-downsampled to it by an integer factor, in the model, so training and a rollout
see the same pixels. In training, ``shift`` pads the (downsampled) image by that many pixels, replicating its
border, and crops it back at a random offset per sample (DrQ's random shift).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from tempovla.policy.config import IMAGE_ENCODERS


def to_float(image: torch.Tensor) -> torch.Tensor:
    """uint8 ``(B, H, W, 3)`` -> float ``(B, 3, H, W)`` in ``[-0.5, 0.5]``."""
    return image.permute(0, 3, 1, 2).float() / 255.0 - 0.5


def area_downsample(x: torch.Tensor, size: int) -> torch.Tensor:
    """``(B, C, H, W)`` averaged over ``H / size`` square blocks to ``(B, C, size, size)`` (identity at ``size``)."""
    side = x.shape[-1]
    if size <= 0 or side == size:
        return x
    if side % size or x.shape[-2] != side:
        raise ValueError(f"a {x.shape[-2]}x{side} camera image cannot be area-downsampled to {size}x{size}")
    return F.avg_pool2d(x, side // size)


def random_shift(
    x: torch.Tensor, pad: int, generator: torch.Generator | None = None, uniform: torch.Tensor | None = None
) -> torch.Tensor:
    """Each image of ``(B, C, H, W)`` shifted by up to ``pad`` pixels each way, its border replicated (DrQ).

    The offsets come from ``uniform`` ``(B, 2)`` draws in ``[0, 1)`` when given (the dataset draws them per sample,
    so a step does not depend on how its batch is split), else from ``generator``.
    """
    if pad <= 0:
        return x
    b, _, h, w = x.shape
    padded = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    if uniform is None:
        offsets = torch.randint(0, 2 * pad + 1, (b, 2), generator=generator, device=x.device)
    else:
        offsets = (uniform.to(x.device) * (2 * pad + 1)).long().clamp_(0, 2 * pad)
    return torch.stack([padded[i, :, dy : dy + h, dx : dx + w] for i, (dy, dx) in enumerate(offsets.tolist())])


class GridCNN(nn.Sequential):
    """Four strided convolutions: ``(B, 3, H, W)`` -> ``(B, 16, d)`` tokens (a 4 x 4 grid)."""

    def __init__(self, d: int) -> None:
        super().__init__(
            nn.Conv2d(3, 32, 5, stride=2, padding=2),
            nn.SiLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1),
            nn.SiLU(),
            nn.Conv2d(64, 64, 3, stride=2, padding=1),
            nn.SiLU(),
            nn.Conv2d(64, d, 3, stride=2, padding=1),
            nn.AdaptiveAvgPool2d(4),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x).flatten(2).transpose(1, 2)


def _group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, channels // 16), channels)


class BasicBlock(nn.Module):
    """A ResNet basic block with GroupNorm: two 3x3 convolutions and a (projected) skip."""

    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)
        self.norm1 = _group_norm(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1, bias=False)
        self.norm2 = _group_norm(c_out)
        self.skip = (
            nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False), _group_norm(c_out))
            if stride != 1 or c_in != c_out
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.relu(self.norm1(self.conv1(x)))
        return F.relu(self.norm2(self.conv2(h)) + self.skip(x))


class SpatialSoftmax(nn.Module):
    """``(B, C, H, W)`` features -> ``(B, K, 2)`` keypoints: each of K learned feature maps (a 1x1 convolution) as a
    softmax over positions, and its expected ``(x, y)`` in ``[-1, 1]``."""

    def __init__(self, channels: int, keypoints: int) -> None:
        super().__init__()
        self.maps = nn.Conv2d(channels, keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        logits = self.maps(x).flatten(2) / self.log_temperature.exp()  # (B, K, H W)
        attn = logits.softmax(dim=-1)
        ys, xs = torch.meshgrid(
            torch.linspace(-1.0, 1.0, h, device=x.device), torch.linspace(-1.0, 1.0, w, device=x.device), indexing="ij"
        )
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)  # (H W, 2)
        return attn @ grid


class ResNetKeypoints(nn.Module):
    """A GroupNorm ResNet and a spatial softmax: ``(B, 3, S, S)`` -> ``(B, K + 1, d)`` tokens.

    Args:
        d: token width.
        keypoints: K, keypoint tokens a camera.
        widths: channels of the stem and of each stage (every stage after the first halves the resolution).
    """

    def __init__(self, d: int, keypoints: int = 16, widths: tuple[int, ...] = (32, 32, 64, 128)) -> None:
        super().__init__()
        stem, *stages = widths
        self.stem = nn.Sequential(nn.Conv2d(3, stem, 3, stride=2, padding=1, bias=False), _group_norm(stem), nn.ReLU())
        blocks, c = [], stem
        for i, width in enumerate(stages):
            blocks.append(BasicBlock(c, width, stride=1 if i == 0 else 2))
            c = width
        self.blocks = nn.Sequential(*blocks)
        self.keypoints = SpatialSoftmax(c, keypoints)
        self.keypoint_proj = nn.Linear(2, d)
        self.keypoint_embed = nn.Parameter(torch.randn(keypoints, d) * 0.02)
        self.pooled_proj = nn.Linear(c, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = self.blocks(self.stem(x))
        points = self.keypoint_proj(self.keypoints(feats)) + self.keypoint_embed
        pooled = self.pooled_proj(feats.mean(dim=(2, 3)))[:, None]
        return torch.cat([points, pooled], dim=1)


class ImageEncoder(nn.Module):
    """A camera encoder: uint8 ``(B, H, W, 3)`` -> ``(B, N, d)`` tokens (see the module docstring).

    Args:
        d: token width.
        kind: one of :data:`IMAGE_ENCODERS`.
        encoder_size: the side the ``resnet`` encoder sees (0: the camera's own); ignored by ``cnn``.
        shift: the random shift in training, pixels at ``encoder_size`` (0: none).
    """

    def __init__(self, d: int, kind: str = "cnn", *, encoder_size: int = 0, shift: int = 0) -> None:
        super().__init__()
        if kind not in IMAGE_ENCODERS:
            raise ValueError(f"unknown image encoder {kind!r} (choose from {', '.join(IMAGE_ENCODERS)})")
        self.kind, self.encoder_size, self.shift = kind, encoder_size, shift
        self.net = GridCNN(d) if kind == "cnn" else ResNetKeypoints(d)

    def forward(
        self, image: torch.Tensor, *, generator: torch.Generator | None = None, shift: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``(B, H, W, 3)`` uint8 -> ``(B, N, d)``; in training the random shift's offsets come from ``shift``
        ``(B, 2)`` uniform draws when given, else from ``generator`` (:func:`random_shift`)."""
        x = to_float(image)
        if self.kind == "resnet":
            x = area_downsample(x, self.encoder_size)
        if self.training:
            x = random_shift(x, self.shift, generator, shift)
        return self.net(x)
