"""The neural displacement field of the garment refinement (paper Eq. nn).

``Delta V = f_phi(V, V_rest)``: an MLP over a sinusoidal encoding of each vertex's position on the
posed garment G and on the rest garment G_rest. Optimising phi instead of the vertices couples them
(a network learns low frequencies first, Rahaman et al. 2019), so the first phase of the refinement
moves the garment smoothly; the free-vertex phase adds the detail.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["DisplacementField", "positional_encoding"]


def positional_encoding(points: torch.Tensor, frequencies: int) -> torch.Tensor:
    """``[p, sin(2^k pi p), cos(2^k pi p)]`` for ``k < frequencies`` (period 2 m at ``k = 0``).

    Args:
        points: ``(N, D)`` coordinates in metres.
        frequencies: number of octaves (0: ``points`` alone).

    Returns:
        ``(N, D (1 + 2 frequencies))``.
    """
    parts = [points]
    for k in range(frequencies):
        angle = (2.0 ** k) * math.pi * points
        parts += [torch.sin(angle), torch.cos(angle)]
    return torch.cat(parts, -1)


class DisplacementField(nn.Module):
    """``f_phi(V, V_rest) -> Delta V``, an MLP that starts as the zero displacement.

    Args:
        posed: ``(V, 3)`` the garment's vertices V (fixed inputs of the field).
        rest: ``(V, 3)`` their positions on G_rest.
        hidden: width of the hidden layers.
        layers: number of hidden layers (softplus).
        frequencies: octaves of :func:`positional_encoding`.
        scale: metres of displacement per unit of output.
        seed: seed of the initial weights.
    """

    def __init__(self, posed: torch.Tensor, rest: torch.Tensor, hidden: int = 128, layers: int = 3,
                 frequencies: int = 4, scale: float = 0.05, seed: int = 0) -> None:
        super().__init__()
        if posed.shape != rest.shape or posed.ndim != 2 or posed.shape[1] != 3:
            raise ValueError(f"posed and rest must both be (V, 3), got {tuple(posed.shape)} and {tuple(rest.shape)}")
        centred = torch.cat([posed - posed.mean(0), rest - rest.mean(0)], -1)
        self.register_buffer("encoded", positional_encoding(centred.float(), frequencies))
        self.scale = float(scale)
        generator = torch.Generator().manual_seed(int(seed))
        dims = [self.encoded.shape[1]] + [hidden] * layers
        blocks: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            blocks += [nn.Linear(a, b), nn.Softplus(beta=10.0)]
        self.body = nn.Sequential(*blocks)
        self.head = nn.Linear(dims[-1], 3)
        with torch.no_grad():
            for module in self.body:
                if isinstance(module, nn.Linear):
                    bound = 1.0 / math.sqrt(module.in_features)
                    module.weight.copy_(torch.empty_like(module.weight).uniform_(-bound, bound, generator=generator))
                    module.bias.copy_(torch.empty_like(module.bias).uniform_(-bound, bound, generator=generator))
            self.head.weight.zero_()
            self.head.bias.zero_()

    def forward(self) -> torch.Tensor:
        """``(V, 3)`` displacements in metres."""
        return self.head(self.body(self.encoded)) * self.scale
