"""The NI++ inpainting network: a small U-Net of partial convolutions (Liu et al. 2018) on the
sphere, filling what the warped source panorama never saw.

Input (B, 4, H, W) float32: the warped map as `encode(rgb)` = log1p(rgb) / LOG_SCALE (3 channels)
and the mask itself as a fourth channel, with the mask (B, 1, H, W) of seen pixels (1 = seen).
Output (B, 3, H, W): the whole map in the same log space (`decode` turns it back into linear HDR).

A partial convolution sees only seen pixels: it convolves x * mask, rescales by the window's
size over its count of seen pixels, and marks its output seen where any input was; so the
output does not depend on what the input holds where the mask is 0 (tests/test_ni.py). Padding
is the sphere's: columns wrap across the seam, and the rows past a pole are the rows beside it
half a turn away (flipped), so a feature is continuous over the poles too. H and W must be
divisible by 2 ** len(channels).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cuboidmaps import conventions as cv

#: log1p(radiance) / LOG_SCALE keeps the thesis's HDR units (ambient ~1e2..1e4, lights ~4e4)
#: near [0, 1.1].
LOG_SCALE = 10.0


def encode(rgb: torch.Tensor) -> torch.Tensor:
    """Linear HDR (>= 0) -> the network's log space."""
    return torch.log1p(rgb.clamp(min=0)) / LOG_SCALE


def decode(y: torch.Tensor) -> torch.Tensor:
    """The network's log space -> linear HDR, >= 0 (clamped so expm1 cannot overflow float32)."""
    return torch.expm1((y * LOG_SCALE).clamp(min=0.0, max=80.0))


def pad_sphere(x: torch.Tensor, p: int) -> torch.Tensor:
    """(B, C, H, W) padded by p on each side as an equirect wraps: circular across the seam,
    over each pole the neighbouring rows half a turn round (flipped)."""
    if p == 0:
        return x
    w = x.shape[-1]
    top = torch.roll(x[..., :p, :].flip(-2), w // 2, dims=-1)
    bottom = torch.roll(x[..., -p:, :].flip(-2), w // 2, dims=-1)
    x = torch.cat([top, x, bottom], dim=-2)
    return torch.cat([x[..., -p:], x, x[..., :p]], dim=-1)


class PartialConv2d(nn.Module):
    """Partial convolution, square kernel k (odd), stride s, sphere padding k // 2.
    forward(x (B, Cin, H, W), mask (B, 1, H, W) in {0, 1}) -> (y (B, Cout, H/s, W/s), mask')."""

    def __init__(self, cin: int, cout: int, k: int = 3, stride: int = 1):
        super().__init__()
        if k % 2 != 1:
            raise ValueError(f"kernel size must be odd, got {k}")
        self.conv = nn.Conv2d(cin, cout, k, stride=stride, padding=0, bias=True)
        self.k, self.stride = k, stride

    def forward(self, x: torch.Tensor, mask: torch.Tensor):
        p = self.k // 2
        with torch.no_grad():
            # seen pixels per window: a box sum (average pool times the window's size)
            seen = F.avg_pool2d(pad_sphere(mask, p), self.k, stride=self.stride) * (self.k * self.k)
            valid = (seen > 0).to(x.dtype)
            ratio = (self.k * self.k) / seen.clamp(min=1.0) * valid
        raw = F.conv2d(pad_sphere(x * mask, p), self.conv.weight, None, stride=self.stride)
        y = (raw * ratio + self.conv.bias.view(1, -1, 1, 1)) * valid
        return y, valid


class MaskedUNet(nn.Module):
    """Encoder of strided partial convolutions (channels per level), decoder of nearest
    upsampling, skip concatenation and partial convolutions, a last 3x3 partial convolution to
    3 log-space channels. The mask of a concatenation is the union of its parts' masks."""

    def __init__(self, channels: tuple[int, ...] = (16, 32, 64, 64, 64), in_channels: int = 4):
        super().__init__()
        self.channels = tuple(int(c) for c in channels)
        enc, cin = [], in_channels
        for i, c in enumerate(self.channels):
            enc.append(PartialConv2d(cin, c, 5 if i == 0 else 3, stride=2))
            cin = c
        self.enc = nn.ModuleList(enc)
        skips = [in_channels, *self.channels[:-1]]
        dec = []
        for i in reversed(range(len(self.channels))):
            out = skips[i] if i > 0 else 16
            dec.append(PartialConv2d(cin + skips[i], out, 3))
            cin = out
        self.dec = nn.ModuleList(dec)
        self.head = nn.Conv2d(cin, 3, 1)

    @property
    def factor(self) -> int:
        return 2 ** len(self.channels)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        if h % self.factor or w % self.factor:
            raise ValueError(f"input {h}x{w} must be divisible by {self.factor}")
        # the input skip joins the last decoder level under the union mask: zero what is unseen
        x = x * mask
        feats = [(x, mask)]
        for conv in self.enc:
            x, mask = conv(x, mask)
            x = F.relu(x)
            feats.append((x, mask))
        feats.pop()
        for conv in self.dec:
            sx, sm = feats.pop()
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            mask = F.interpolate(mask, scale_factor=2, mode="nearest")
            x, mask = conv(torch.cat([x, sx], 1), torch.maximum(mask, sm))
            x = F.leaky_relu(x, 0.2)
        return self.head(x)


def network_input(rgb: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, H, W, 3) warped linear HDR and (B, H, W) mask -> the network's (x (B, 4, H, W),
    mask (B, 1, H, W)); unseen pixels are zeroed (the partial convolutions ignore them anyway)."""
    m = mask.to(torch.float32)[:, None]
    x = encode(rgb.permute(0, 3, 1, 2)) * m
    return torch.cat([x, m], 1), m


def solid_angle_weights(height: int, width: int) -> torch.Tensor:
    """(1, 1, H, 1) each row's solid angle over the mean row's: an equirect's poles are
    oversampled, so a loss per pixel would weight them cos(latitude)^-1 too much."""
    rows = torch.from_numpy(cv.solid_angles(height, width)).to(torch.float32)
    return (rows / rows.mean()).view(1, 1, height, 1)
