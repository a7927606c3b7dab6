"""Dense, batched GATv2 (Brody et al., ICLR 2022) over a robot + pedestrians graph.

Graph semantics (documented because PyG leaves them to the caller):
- Fully connected among *present* nodes, plus one self loop on every node (PyG `add_self_loops=True`).
- An absent node (mask 0) neither sends nor receives messages: it is removed from every other row and
  its own row holds only its self loop, so its output stays finite and is ignored downstream.
- The robot node (index 0) is always present.

Parameterisation is PyG's `GATv2Conv(share_weights=False, concat=...)`: `lin_l` projects the source
(neighbour j, also the value vector, self loop included), `lin_r` projects the target i, each with its
own bias; `att` is (1, H, C); the output bias is added after the head concat/mean. With the weights
copied over, the outputs and attention weights match PyG to float32 precision (tests/test_nets.py).

The score cannot be factored per node (LeakyReLU sits between the sum and `att`), so a full layer
forms a (B, Nd, Ns, H, C) tensor. To stay cheap the layer also runs bipartite-style on a subset of
target rows (`x_dst`); the encoder's last layer only needs the robot row, which costs O(N) not O(N^2).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .mlp import mlp, run_sequential


def _glorot_(t: Tensor) -> None:
    """PyG's glorot: U(+-sqrt(6 / (fan_in + fan_out))) with fans taken from the last two dims."""
    a = math.sqrt(6.0 / (t.size(-2) + t.size(-1)))
    with torch.no_grad():
        t.uniform_(-a, a)


class DenseGATv2Conv(nn.Module):
    """One multi-head GATv2 layer on dense, masked node tensors.

    Args:
        in_dim: node feature width F.
        out_dim: channels per head C.
        heads: number of attention heads H.
        concat: concatenate heads (H*C outputs) if True, else average them (C outputs).
        negative_slope: LeakyReLU slope inside the score (0.2 as in GATv2/PyG).
        bias: learnable biases on lin_l, lin_r and the output (PyG default).
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        heads: int = 1,
        concat: bool = True,
        negative_slope: float = 0.2,
        bias: bool = True,
    ) -> None:
        super().__init__()
        self.in_dim, self.out_dim, self.heads = in_dim, out_dim, heads
        self.concat, self.negative_slope = concat, negative_slope
        self.lin_l = nn.Linear(in_dim, heads * out_dim, bias=bias)  # source j: key + value
        self.lin_r = nn.Linear(in_dim, heads * out_dim, bias=bias)  # target i: query
        self.att = nn.Parameter(torch.empty(1, heads, out_dim))
        self.bias = (
            nn.Parameter(torch.empty(heads * out_dim if concat else out_dim)) if bias else None
        )
        self.reset_parameters()

    @property
    def output_dim(self) -> int:
        return self.heads * self.out_dim if self.concat else self.out_dim

    def reset_parameters(self) -> None:
        """Glorot weights and att, U(+-1/sqrt(F)) lin biases, zero output bias (as PyG)."""
        for lin in (self.lin_l, self.lin_r):
            _glorot_(lin.weight)
            if lin.bias is not None:
                bound = 1.0 / math.sqrt(self.in_dim)
                nn.init.uniform_(lin.bias, -bound, bound)
        _glorot_(self.att)
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    def forward(
        self,
        x: Tensor,
        node_mask: Tensor,
        x_dst: Tensor | None = None,
        return_attention: bool = False,
    ) -> Tensor | tuple[Tensor, Tensor]:
        """Apply the layer.

        Args:
            x: (B, Ns, F) source node features; must be finite (zero absent nodes beforehand).
            node_mask: (B, Ns) bool, True for present nodes.
            x_dst: optional (B, Nd, F) target features for nodes 0..Nd-1 of `x` (Nd <= Ns), e.g.
                `x[:, :1]` to compute only the robot row. Defaults to `x` (all rows).
            return_attention: also return alpha of shape (B, H, Nd, Ns) (zeros on non-edges).

        Returns:
            (B, Nd, H*C) if concat else (B, Nd, C) [, alpha].
        """
        b, ns, _ = x.shape
        x_dst = x if x_dst is None else x_dst
        nd = x_dst.shape[1]
        h, c = self.heads, self.out_dim
        xl = F.linear(x, self.lin_l.weight, self.lin_l.bias)  # (B, Ns, H*C)
        xr = F.linear(x_dst, self.lin_r.weight, self.lin_r.bias)  # (B, Nd, H*C)
        z = xr.unsqueeze(2) + xl.unsqueeze(1)  # (B, Nd, Ns, H*C)
        # in place (the same numbers, one (B, Nd, Ns, H*C) tensor fewer): the add's backward needs no
        # output and LeakyReLU's reads only its result, which autograd allows for a positive slope
        z = F.leaky_relu(z, self.negative_slope, inplace=self.negative_slope > 0)
        # per-head dot with att as one matmul against a block-diagonal (H*C, H) matrix (faster on CPU
        # than mul + sum): att_bd[h*C + c, k] = att[h, c] * [h == k]
        score = z @ self._att_block_diagonal(x.dtype)  # (B, Nd, Ns, H)

        # edge j -> i iff both present, or i == j (self loop on every node).
        eye = self._eye(nd, ns, torch.bool, x.device)  # (Nd, Ns)
        present = node_mask.bool()
        adj = (present[:, :nd, None] & present[:, None, :]) | eye  # (B, Nd, Ns)
        score = score.masked_fill_(~adj.unsqueeze(-1), float("-inf"))  # in place on the matmul's output
        alpha = torch.softmax(score, dim=2)  # (B, Nd, Ns, H); every row has its self loop

        # out[b,i,h] = sum_j alpha[b,i,j,h] * xl[b,j,h]: one contiguous bmm over all heads, keeping
        # only the head-diagonal blocks; wasting H x the (tiny) FLOPs beats a strided per-head bmm
        mix = alpha.transpose(2, 3).reshape(b, nd * h, ns) @ xl  # (B, Nd*H, H*C)
        out = mix.view(b, nd, h, h, c).diagonal(dim1=2, dim2=3).transpose(2, 3)  # (B, Nd, H, C)
        out = out.reshape(b, nd, h * c) if self.concat else out.mean(dim=2)
        if self.bias is not None:
            out = out.add_(self.bias) if out._base is None else out + self.bias  # fresh: in place
        if return_attention:
            return out, alpha.permute(0, 3, 1, 2)  # (B, H, Nd, Ns)
        return out

    def _att_block_diagonal(self, dtype: torch.dtype) -> Tensor:
        """att as the (H*C, H) block-diagonal matrix of the score matmul. A frozen layer's (the base's)
        is made once per `att` storage and in-place version (load_state_dict and .to() move them on);
        a trainable one every call, for its graph (an optimiser's fused step keeps the version)."""
        h, c = self.heads, self.out_dim

        def build() -> Tensor:
            eye_h = self._eye(h, h, dtype, self.att.device)
            return (self.att[0].unsqueeze(-1) * eye_h.unsqueeze(1)).reshape(h * c, h)

        if self.att.requires_grad:
            return build()
        key = (self.att.data_ptr(), self.att._version, dtype)
        cached = self.__dict__.get("_att_bd")
        if cached is None or cached[0] != key:
            with torch.inference_mode(False), torch.no_grad():
                cached = (key, build())
            self.__dict__["_att_bd"] = cached
        return cached[1]

    def _eye(self, n: int, m: int, dtype: torch.dtype, device: torch.device) -> Tensor:
        """torch.eye(n, m), made once per shape, dtype and device (a constant: the same numbers; at
        batch 1 its two allocations per call were a tenth of an encoder pass)."""
        key = (n, m, dtype, device)
        cache = self.__dict__.setdefault("_eyes", {})
        if key not in cache:
            with torch.inference_mode(False), torch.no_grad():
                cache[key] = torch.eye(n, m, dtype=dtype, device=device)
        return cache[key]

    def extra_repr(self) -> str:
        return f"{self.in_dim}, {self.out_dim}, heads={self.heads}, concat={self.concat}"


class GraphEncoder(nn.Module):
    """Obs dict -> (B, 2*embed_dim) robot feature: [robot embedding, GATv2 robot-node output].

    Robot (5) and pedestrian (4) features are embedded to `embed_dim` by separate MLPs, stacked as
    node 0 and nodes 1..N, and passed through `num_layers` GATv2 layers (ELU between/after them, as
    in GAT). Layers before the last run on the full graph (pedestrian-pedestrian interaction); the
    last layer only computes the robot row, which is all the heads read. Weights are shared over
    nodes, so any N (including 0) works. Absent pedestrians are zeroed before embedding, so garbage
    (even NaN/inf) in padded slots cannot leak into the output.
    """

    def __init__(
        self,
        robot_dim: int = 5,
        ped_dim: int = 4,
        embed_dim: int = 32,
        heads: int = 2,
        num_layers: int = 1,
    ) -> None:
        super().__init__()
        if embed_dim % heads:
            raise ValueError(f"embed_dim={embed_dim} must be divisible by heads={heads}")
        if num_layers < 1:
            raise ValueError("num_layers must be >= 1")
        self.robot_mlp = mlp(robot_dim, (embed_dim, embed_dim))
        self.ped_mlp = mlp(ped_dim, (embed_dim, embed_dim))
        self.gat = nn.ModuleList(
            DenseGATv2Conv(embed_dim, embed_dim // heads, heads=heads) for _ in range(num_layers)
        )
        self.out_dim = 2 * embed_dim

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        robot, peds, mask = obs["robot"], obs["pedestrians"], obs["mask"]  # (B,5) (B,N,4) (B,N)
        present = mask > 0.5  # (B, N) bool
        peds = torch.where(present.unsqueeze(-1), peds, peds.new_zeros(()))
        r = run_sequential(self.robot_mlp, robot)  # (B, E)
        x = torch.cat([r.unsqueeze(1), run_sequential(self.ped_mlp, peds)], dim=1)  # (B, 1+N, E)
        robot_present = torch.ones(present.shape[0], 1, dtype=torch.bool, device=present.device)
        node_mask = torch.cat([robot_present, present], dim=1)  # (B, 1+N)
        for layer in self.gat[:-1]:
            x = F.elu(layer(x, node_mask))  # (B, 1+N, E) full graph (not in place: ELU's in-place
            # backward differentiates through its result, which rounds differently)
        h = F.elu(self.gat[-1](x, node_mask, x_dst=x[:, :1]))[:, 0]  # (B, E) robot row only
        return torch.cat([r, h], dim=-1)  # (B, 2E)
