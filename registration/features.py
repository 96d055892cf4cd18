"""DGCNN point features on a static xyz kNN graph (built once per cloud)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def gather_neighbours(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """(B, N, C) values at (B, L, k) indices -> (B, L, k, C)."""
    B, N, C = x.shape
    _, L, k = idx.shape
    flat = idx.reshape(B, L * k) + (torch.arange(B, device=x.device) * N).view(B, 1)
    # index_select, not advanced indexing: the same values 3-5x faster on CPU
    return x.reshape(B * N, C).index_select(0, flat.reshape(-1)).view(B, L, k, C)


class EdgeLayer(nn.Module):
    """1x1 Conv2d over the (point, neighbour) grid + BN + ReLU, written as a channels-last Linear
    (identical maths, faster on CPU). No bias: BN would cancel it."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.linear = nn.Linear(in_channels, out_channels, bias=False)
        self.bn = nn.BatchNorm1d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (..., C_in) -> (..., C_out)
        if not self.training:  # eval: BN folded into the linear map, one pass over the edges
            W, b = self.folded()
            return torch.nn.functional.linear(x, W, b).relu_()
        shape = x.shape[:-1]
        y = self.bn(self.linear(x).reshape(-1, self.linear.out_features))
        return torch.relu(y).view(*shape, -1)

    def folded(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(C_out, C_in) weight and (C_out,) bias of the linear map with eval-mode BN folded in."""
        bn = self.bn
        scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)  # (C_out,)
        return self.linear.weight * scale.unsqueeze(1), bn.bias - bn.running_mean * scale

    def pooled(self, x: torch.Tensor) -> torch.Tensor:
        """forward(x).amax(dim=-2) for (..., k, C_in) x. In eval mode the bias and ReLU follow the
        max (both are monotone, so the result is identical) and the (..., k, C_out) output is never
        biased or rectified: 0.8 ms less for the last edge layer at 2048 points."""
        if self.training:
            return self(x).amax(dim=-2)
        W, b = self.folded()
        return (x @ W.T).amax(dim=-2).add_(b).relu_()


class DGCNN(nn.Module):
    """Edge features e_ij = x_j - x_i on the fixed kNN graph, a stack of edge layers each
    max-pooled over the k neighbours, concatenated and embedded to emb_dims.

    edge_conv "static": every layer maps the same edge vectors (each point sees its k neighbours,
    as in the paper's DGCNN on a static graph). "propagated": from the second layer on, each layer
    maps [f_j - f_i, f_i] of the previous layer's pooled features over the same graph (EdgeConv),
    so the receptive field grows by one neighbourhood per layer. Both see only relative positions:
    the features are translation invariant."""

    def __init__(self, k: int, conv_channels: Sequence[int] = (32, 32, 64, 128), emb_dims: int = 512,
                 edge_conv: str = "static") -> None:
        super().__init__()
        if edge_conv not in ("static", "propagated"):
            raise ValueError(f"edge_conv must be 'static' or 'propagated', got {edge_conv!r}")
        self.k = k
        self.propagated = edge_conv == "propagated"
        widths = [2 * c for c in conv_channels[:-1]] if self.propagated else list(conv_channels[:-1])
        chans_in = [3, *widths]
        self.layers = nn.ModuleList(EdgeLayer(a, b) for a, b in zip(chans_in, conv_channels))
        self.embed = EdgeLayer(sum(conv_channels), emb_dims)  # Conv1d 1x1 + BN + ReLU per point
        self.emb_dims = emb_dims

    def forward(self, xyz: torch.Tensor, knn: torch.Tensor) -> torch.Tensor:
        """xyz (B, N, 3), knn (B, N, K>=k) -> features (B, N, emb_dims)."""
        idx = knn[..., : self.k]  # (B, N, k)
        x = gather_neighbours(xyz, idx) - xyz.unsqueeze(2)  # (B, N, k, 3)
        pooled = []
        for i, layer in enumerate(self.layers):
            last = i == len(self.layers) - 1
            if self.propagated and i > 0:
                f = pooled[-1]  # (B, N, C)
                centre = f.unsqueeze(2).expand(-1, -1, idx.shape[-1], -1)  # (B, N, k, C)
                x = torch.cat([gather_neighbours(f, idx) - centre, centre], dim=-1)  # (B, N, k, 2C)
            if last:
                pooled.append(layer.pooled(x))  # the last edge layer's output is only pooled
            else:
                x = layer(x)  # (B, N, k, C)
                pooled.append(x.amax(dim=2))  # (B, N, C)
        return self.embed(torch.cat(pooled, dim=-1))  # (B, N, emb)
