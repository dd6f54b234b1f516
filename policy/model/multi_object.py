"""Multi-object encoder (paper Sec. 3.2): pre-norm transformer blocks over the latent nodes of
ALL objects of a scene, with a 3-D rotary position embedding on the node centres.

Tokens are the latent nodes of every object of a batch, ordered by scene; attention runs within
a scene only (each scene's tokens attend to each other, never to another scene's), which is the
block-diagonal mask of a batch computed scene by scene (cheaper than one masked T x T product).

3-D RoPE: the head dimension is split in three equal parts of ``2 * f`` channels (``f =
head_dim // 6``; leftover channels are not rotated); part ``a`` is rotated by the angles
``p_a * omega_k`` with ``p`` the node centre in the camera frame [m] and ``omega_k = 2 pi /
lambda_k`` [rad/m], the wavelengths ``lambda_k`` log-spaced in [min, max]. Attention scores then
depend only on the relative positions of the nodes.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["MultiObjectEncoder", "RotaryEmbedding3d", "TransformerBlock"]


class RotaryEmbedding3d(nn.Module):
    """Per-axis rotary embedding of 3-D positions.

    Args:
        head_dim: Channels per head.
        min_wavelength_m, max_wavelength_m: Wavelength range [m].
    """

    def __init__(self, head_dim: int, min_wavelength_m: float, max_wavelength_m: float):
        super().__init__()
        self.freqs = head_dim // 6  # frequencies per axis
        if self.freqs < 1:
            raise ValueError(f"3-D RoPE needs head_dim >= 6, found {head_dim}")
        wl = torch.logspace(math.log10(min_wavelength_m), math.log10(max_wavelength_m), self.freqs, dtype=torch.float64)
        self.register_buffer("omega", (2 * math.pi / wl).float(), persistent=False)  # (f,) rad/m
        self.rot = 6 * self.freqs  # rotated channels

    def angles(self, pos_m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """cos, sin of the rotation angles, each (T, 3 f), for positions (T, 3) [m]."""
        ang = (pos_m[:, :, None] * self.omega).flatten(1)  # (T, 3 f): x freqs, y freqs, z freqs
        return ang.cos(), ang.sin()

    def forward(self, x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
        """Rotate queries or keys ``x`` (..., T, head_dim)."""
        half = self.rot // 2
        x1, x2, rest = x[..., :half], x[..., half:self.rot], x[..., self.rot:]
        return torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos, rest], -1)


class TransformerBlock(nn.Module):
    """Pre-norm block: x + Attn(LN(x)), then x + MLP(LN(x)).

    Args:
        channels: Token width C.
        heads: Attention heads.
        mlp_ratio: MLP hidden width / C.
        rope: The shared rotary embedding.
    """

    def __init__(self, channels: int, heads: int, mlp_ratio: int, rope: RotaryEmbedding3d):
        super().__init__()
        self.heads = heads
        self.ln1 = nn.LayerNorm(channels)
        self.qkv = nn.Linear(channels, 3 * channels)
        self.proj = nn.Linear(channels, channels)
        self.ln2 = nn.LayerNorm(channels)
        self.mlp = nn.Sequential(nn.Linear(channels, mlp_ratio * channels), nn.GELU(), nn.Linear(mlp_ratio * channels, channels))
        self.rope = rope

    def attention(self, x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
        """Self-attention among the tokens ``x`` (T, C) of ONE scene."""
        t, c = x.shape
        qkv = self.qkv(x).view(t, 3, self.heads, c // self.heads).permute(1, 2, 0, 3)  # (3, H, T, hd)
        (q, k), v = self.rope(qkv[:2], cos, sin), qkv[2]  # queries and keys rotated in one pass
        y = F.scaled_dot_product_attention(q[None], k[None], v[None])[0]  # (H, T, hd)
        return self.proj(y.transpose(0, 1).reshape(t, c))

    def forward(self, x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor, counts: list[int]) -> torch.Tensor:
        """x (T, C) ordered by scene, ``counts`` tokens per scene -> (T, C)."""
        h = self.ln1(x)
        parts = zip(h.split(counts), cos.split(counts), sin.split(counts))
        x = x + torch.cat([self.attention(hs, cs, ss) for hs, cs, ss in parts])
        return x + self.mlp(self.ln2(x))


class MultiObjectEncoder(nn.Module):
    """K transformer blocks over the latent nodes of every object of each scene.

    Args:
        channels: Token width C (the latent feature size).
        num_blocks: K.
        heads: Attention heads (C divisible by heads).
        mlp_ratio: MLP hidden width / C.
        min_wavelength_m, max_wavelength_m: RoPE wavelength range [m].
    """

    def __init__(self, channels: int, num_blocks: int, heads: int, mlp_ratio: int, min_wavelength_m: float, max_wavelength_m: float):
        super().__init__()
        self.rope = RotaryEmbedding3d(channels // heads, min_wavelength_m, max_wavelength_m)
        self.blocks = nn.ModuleList([TransformerBlock(channels, heads, mlp_ratio, self.rope) for _ in range(num_blocks)])
        self.ln_f = nn.LayerNorm(channels)

    def forward(self, data: torch.Tensor, pos_m: torch.Tensor, scene_id: torch.Tensor) -> torch.Tensor:
        """Update latent features.

        Args:
            data: (T, C) latent node features, ordered by scene.
            pos_m: (T, 3) node centres in the camera frame [m].
            scene_id: (T,) int64 scene of each node (non-decreasing).

        Returns:
            (T, C) updated features.
        """
        if scene_id.numel() > 1 and bool((scene_id[1:] < scene_id[:-1]).any()):
            raise ValueError("scene_id: tokens must be ordered by scene (non-decreasing)")
        counts = torch.unique_consecutive(scene_id, return_counts=True)[1].tolist()
        cos, sin = self.rope.angles(pos_m.to(data.dtype))
        x = data
        for block in self.blocks:
            x = block(x, cos, sin, counts)
        return self.ln_f(x)
