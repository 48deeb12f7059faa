"""The networks: a Gated Transformer-XL for the lower body, MLPs for the upper body and the critic.

The GTrXL follows Parisotto et al. (2020) in the configuration of the JAEGER paper (appendix,
"Transformer Architecture Parameters") and the shape of datvodinh/ppo-transformer, which the paper
points to: an input embedding, then blocks of pre-LayerNorm multi-head attention and a feed-forward
net, each joined to its input by a GRU gate instead of a residual; sinusoidal relative position
embeddings are added to the keys/values (memory), not to the query.

Memory (Transformer-XL): the memory of block ``i`` holds that block's *inputs* for the previous
``memory_length`` steps. A step therefore costs one token per block attending to at most
``memory_length + 1`` keys -- the 15-step window is never re-encoded. ``memory_valid`` marks which
slots belong to the current episode, so nothing leaks across episode starts.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def sinusoidal_embedding(length: int, dim: int) -> torch.Tensor:
    """[length, dim] embeddings of the distances length-1, ..., 1, 0 (oldest slot first)."""
    distance = torch.arange(length - 1, -1, -1, dtype=torch.float32)
    inv_freq = 10000.0 ** (-torch.arange(0, dim, 2, dtype=torch.float32) / dim)
    angles = distance[:, None] * inv_freq[None, :]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)[:, :dim]


class GRUGate(nn.Module):
    """out = (1 - z) * x + z * h, with z biased towards the identity by ``bias`` (GTrXL's b_g)."""

    def __init__(self, dim: int, bias: float):
        super().__init__()
        self.w = nn.Linear(dim, 3 * dim, bias=False)  # W_r, W_z, W_g applied to y
        self.u_rz = nn.Linear(dim, 2 * dim, bias=False)  # U_r, U_z applied to x
        self.u_g = nn.Linear(dim, dim, bias=False)  # U_g applied to r * x
        self.bias = nn.Parameter(torch.full((dim,), float(bias)))

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        wr, wz, wg = self.w(y).chunk(3, dim=-1)
        ur, uz = self.u_rz(x).chunk(2, dim=-1)
        r = torch.sigmoid(wr + ur)
        z = torch.sigmoid(wz + uz - self.bias)
        h = torch.tanh(wg + self.u_g(r * x))
        return (1 - z) * x + z * h


class GTrXLBlock(nn.Module):
    def __init__(self, dim: int, num_heads: int, gru_bias: float):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"embed_dim {dim} is not divisible by num_heads {num_heads}")
        self.heads, self.head_dim = num_heads, dim // num_heads
        self.norm_attn, self.norm_ff = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.query = nn.Linear(dim, dim, bias=False)
        self.key_value = nn.Linear(dim, 2 * dim, bias=False)
        self.out = nn.Linear(dim, dim)
        self.ff = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim), nn.GELU())
        self.gate_attn, self.gate_ff = GRUGate(dim, gru_bias), GRUGate(dim, gru_bias)

    def forward(self, x: torch.Tensor, keys: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """x [B, D] the new token; keys [B, K, D] memory + token (+ positions); valid [B, K]."""
        b, k, d = keys.shape
        h, hd = self.heads, self.head_dim
        normed = self.norm_attn(keys)
        q = self.query(self.norm_attn(x)).view(b, h, hd).transpose(0, 1)  # [H, B, hd]
        w_key, w_value = self.key_value.weight.view(2, h, hd, d).unbind(0)  # [H, hd, D] each
        # One query per sample, so the projections are absorbed instead of applied to all K keys:
        # q . (W_k y) = (W_k^T q) . y and sum_j a_j W_v y_j = W_v (sum_j a_j y_j). The same
        # attention at about 1/K of the projection cost (rollouts and, above all, the PPO update).
        query_in_key_space = torch.matmul(q, w_key).transpose(0, 1)  # [B, H, D]
        scores = torch.bmm(normed, query_in_key_space.transpose(1, 2)) / math.sqrt(hd)  # [B, K, H]
        scores = scores.masked_fill(~valid[:, :, None], float("-inf"))
        pooled = torch.bmm(scores.softmax(dim=1).transpose(1, 2), normed)  # [B, H, D]
        attended = torch.matmul(pooled.transpose(0, 1), w_value.transpose(1, 2))  # [H, B, hd]
        attended = attended.transpose(0, 1).reshape(b, d)
        x = self.gate_attn(x, self.out(attended))
        return self.gate_ff(x, self.ff(self.norm_ff(x)))


class GatedTransformerXL(nn.Module):
    """One step of the GTrXL over cached memory. Defaults = the paper's configuration."""

    def __init__(self, input_dim: int, embed_dim: int = 384, num_heads: int = 6, num_blocks: int = 2,
                 memory_length: int = 15, gru_bias: float = 0.0):
        super().__init__()
        self.embed_dim, self.num_blocks, self.memory_length = embed_dim, num_blocks, memory_length
        self.embed = nn.Sequential(nn.Linear(input_dim, embed_dim), nn.GELU())
        nn.init.orthogonal_(self.embed[0].weight, gain=math.sqrt(2))
        self.blocks = nn.ModuleList(GTrXLBlock(embed_dim, num_heads, gru_bias) for _ in range(num_blocks))
        self.register_buffer("positions", sinusoidal_embedding(memory_length + 1, embed_dim), persistent=False)

    def memory_shape(self) -> tuple[int, int, int]:
        return (self.memory_length, self.num_blocks, self.embed_dim)

    def forward(self, token: torch.Tensor, memory: torch.Tensor, valid: torch.Tensor):
        """token [B, in]; memory [B, M, blocks, D]; valid [B, M] -> (out [B, D], memory', valid')."""
        x = self.embed(token)
        keys_valid = torch.cat([valid, torch.ones_like(valid[:, :1])], dim=1)
        new_memory = []
        for i, block in enumerate(self.blocks):
            new_memory.append(x)
            keys = torch.cat([memory[:, :, i], x[:, None]], dim=1) + self.positions
            x = block(x, keys, keys_valid)
        # Slide the window: drop the oldest slot, append this step's block inputs.
        memory = torch.cat([memory[:, 1:], torch.stack(new_memory, dim=1)[:, None].detach()], dim=1)
        return x, memory, keys_valid[:, 1:]


def mlp(sizes: list[int], activation=nn.ELU, out_gain: float = 1.0) -> nn.Sequential:
    """Linear layers of ``sizes`` with ``activation`` between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        linear = nn.Linear(a, b)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(linear.weight, gain=out_gain if last else math.sqrt(2))
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if not last:
            layers.append(activation())
    return nn.Sequential(*layers)


class GaussianHead(nn.Module):
    """Mean from an MLP over ``sizes``; state-independent log standard deviation (rsl_rl style)."""

    def __init__(self, sizes: list[int], init_std: float, activation=nn.ELU):
        super().__init__()
        self.mean = mlp(sizes, activation=activation, out_gain=0.01)
        self.log_std = nn.Parameter(torch.full((sizes[-1],), math.log(init_std)))

    def forward(self, features: torch.Tensor):
        loc = self.mean(features)
        return loc, self.log_std.exp().expand_as(loc)


class LowerActor(nn.Module):
    """GTrXL over the newest per-step observation and cached memory -> Gaussian over leg actions."""

    def __init__(self, step_obs_dim: int, action_dim: int, *, embed_dim: int, num_heads: int,
                 num_blocks: int, memory_length: int, gru_bias: float, hidden_size: int, init_std: float):
        super().__init__()
        self.step_obs_dim = step_obs_dim
        self.transformer = GatedTransformerXL(step_obs_dim, embed_dim, num_heads, num_blocks,
                                              memory_length, gru_bias)
        self.head = GaussianHead([embed_dim, hidden_size, action_dim], init_std, activation=nn.Tanh)

    def forward(self, observation: torch.Tensor, memory: torch.Tensor, valid: torch.Tensor):
        """observation [*B, window * step_obs] (only its newest step is read: memory holds the rest),
        memory [*B', M, blocks, D], valid [*B', M], where B and B' hold the same number of samples."""
        obs_batch, mem_batch = observation.shape[:-1], memory.shape[:-3]
        token = observation[..., -self.step_obs_dim:].reshape(-1, self.step_obs_dim)
        out, memory, valid = self.transformer(token, memory.reshape(-1, *memory.shape[-3:]),
                                              valid.reshape(-1, valid.shape[-1]))
        loc, scale = self.head(out)
        return (loc.reshape(*obs_batch, -1), scale.reshape(*obs_batch, -1),
                memory.reshape(*mem_batch, *memory.shape[1:]), valid.reshape(*mem_batch, -1))


class MLPActor(nn.Module):
    """The upper-body actor: an MLP over the flattened 3-step history (unitree_rl_gym widths)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: list[int], init_std: float):
        super().__init__()
        self.head = GaussianHead([obs_dim, *hidden, action_dim], init_std)

    def forward(self, observation: torch.Tensor):
        return self.head(observation)


class Critic(nn.Module):
    """The centralised value function on the critic state (shared by both groups)."""

    def __init__(self, state_dim: int, hidden: list[int]):
        super().__init__()
        self.net = mlp([state_dim, *hidden, 1])

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(state)
