"""Inlier evaluation: a weight w_i in (0, 1] per correspondence (p_i, q'_i)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from registration.features import gather_neighbours


def _weight(logit: torch.Tensor) -> torch.Tensor:
    return 1.0 - torch.tanh(logit.abs())


class GraphInlierEvaluator(nn.Module):
    """Compares the local edge geometry around p_i with that around q'_i.

    e^p_ik = p_i - p_k and e^q'_ik = q'_i - q'_k over the same ordered k2 neighbours of p_i;
    v is an EdgeConv sliding a (kernel_size x 1) kernel along the neighbour axis; e = v(e^p) - v(e^q').
    u (e_ch -> att -> att) gives per-channel logits whose softmax over the neighbours is tau;
    its hidden layer is the att-channel projection of e that tau weights (so the channel counts
    of tau and of what it weights agree). g (att -> hidden -> 1) gives w = 1 - tanh|g|.
    """

    def __init__(
        self,
        k2: int,
        kernel_size: int = 3,
        edge_channels: tuple[int, int] | list[int] = (16, 32),
        attention_channels: int = 16,
        weight_hidden: int = 8,
    ) -> None:
        super().__init__()
        c1, c2 = edge_channels
        self.k2 = k2
        # layout (B, C, k, N): the neighbour axis is the kernel's first dimension
        self.v = nn.Sequential(
            nn.Conv2d(3, c1, (kernel_size, 1), padding=(kernel_size // 2, 0), bias=False),
            nn.BatchNorm2d(c1),
            nn.LeakyReLU(0.2),
            # no bias: it cancels in v(e^p) - v(e^q')
            nn.Conv2d(c1, c2, (kernel_size, 1), bias=False),
        )
        self.u_hidden = nn.Sequential(nn.Conv2d(c2, attention_channels, 1), nn.ReLU())
        # no bias: a per-channel constant cancels in the softmax over neighbours
        self.u_logits = nn.Conv2d(attention_channels, attention_channels, 1, bias=False)
        self.g = nn.Sequential(
            nn.Conv1d(attention_channels, weight_hidden, 1), nn.ReLU(), nn.Conv1d(weight_hidden, 1, 1)
        )

    def forward(self, src: torch.Tensor, pseudo: torch.Tensor, knn: torch.Tensor) -> torch.Tensor:
        """src, pseudo (B, N, 3), knn (B, N, >=k2) -> w (B, N)."""
        B = src.shape[0]
        idx = knn[..., : self.k2]
        both = torch.cat([src, pseudo], dim=0)  # one pass through v: shared BN statistics
        edges = both.unsqueeze(2) - gather_neighbours(both, torch.cat([idx, idx], dim=0))  # (2B, N, k2, 3)
        if not self.training:
            return self._forward_eval(edges, B)
        f = self.v(edges.permute(0, 3, 2, 1))  # (2B, c2, k', N)
        e = f[:B] - f[B:]  # (B, c2, k', N)
        h = self.u_hidden(e)  # (B, att, k', N)
        tau = torch.softmax(self.u_logits(h), dim=2)  # over the neighbours
        pooled = (tau * h).sum(dim=2)  # (B, att, N)
        return _weight(self.g(pooled).squeeze(1))  # (B, N)

    def _forward_eval(self, edges: torch.Tensor, B: int) -> torch.Tensor:
        """forward's maths channels-last with BN folded, for inference: each (kernel x 1) convolution
        along the neighbour axis is a linear map of a window of neighbours (3.2 -> 2.6 ms at 2048
        points, where mkldnn's tiny convolutions were mostly overhead)."""
        conv1, bn, act, conv2 = self.v
        scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)  # (c1,)
        x = _windows(edges, conv1.kernel_size[0], conv1.padding[0])  # (2B, N, k2, ks * 3)
        x = act(F.linear(x, _window_weight(conv1.weight) * scale[:, None], bn.bias - bn.running_mean * scale))
        f = F.linear(_windows(x, conv2.kernel_size[0], 0), _window_weight(conv2.weight))  # (2B, N, k', c2)
        e = f[:B] - f[B:]  # (B, N, k', c2)
        hidden = self.u_hidden[0]
        h = F.linear(e, hidden.weight[:, :, 0, 0], hidden.bias).relu_()  # (B, N, k', att)
        tau = torch.softmax(F.linear(h, self.u_logits.weight[:, :, 0, 0]), dim=2)  # over the neighbours
        pooled = (tau * h).sum(dim=2)  # (B, N, att)
        g1, _, g2 = self.g
        g = F.linear(F.linear(pooled, g1.weight[:, :, 0], g1.bias).relu_(), g2.weight[:, :, 0], g2.bias)
        return _weight(g.squeeze(-1))  # (B, N)


def _windows(x: torch.Tensor, size: int, pad: int) -> torch.Tensor:
    """(B, N, k, C) -> (B, N, k + 2 pad - size + 1, size * C): each window of `size` consecutive
    neighbours (zero-padded at both ends), flattened neighbour-major."""
    if pad:
        x = F.pad(x, (0, 0, pad, pad))
    B, N, k, C = x.shape
    # unfold gives a strided (B, N, k', C, size) view; a matmul on it ran 15x slower than on a copy
    return x.unfold(2, size, 1).transpose(3, 4).contiguous().view(B, N, k - size + 1, size * C)


def _window_weight(weight: torch.Tensor) -> torch.Tensor:
    """Conv2d weight (out, in, size, 1) -> (out, size * in) in _windows' layout."""
    out, cin, size, _ = weight.shape
    return weight[..., 0].transpose(1, 2).reshape(out, size * cin)


class MLPInlierEvaluator(nn.Module):
    """Ablation: w from an MLP on the concatenated correspondence [p_i, q'_i]."""

    def __init__(self, hidden: tuple[int, int] | list[int] = (32, 16)) -> None:
        super().__init__()
        h1, h2 = hidden
        self.mlp = nn.Sequential(nn.Linear(6, h1), nn.ReLU(), nn.Linear(h1, h2), nn.ReLU(), nn.Linear(h2, 1))

    def forward(self, src: torch.Tensor, pseudo: torch.Tensor, knn: torch.Tensor) -> torch.Tensor:
        return _weight(self.mlp(torch.cat([src, pseudo], dim=-1)).squeeze(-1))  # (B, N)
