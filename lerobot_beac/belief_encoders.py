"""Belief encoders B_phi(b_t | o_{<=t}, a_{<t}): LSTM (the paper's), GRU and a causal Transformer.

Every encoder has the call signature of ``torch.nn.LSTM`` with ``batch_first=True``:
``encoder(x, state) -> (b, state)``, with x (B, T, I) the inputs (o_t, a_{t-1}), b (B, T, H)
the beliefs, and ``state`` None at an episode's start. Training calls it once on whole
episodes (or windows) from ``state=None``; inference calls it one step at a time (T = 1),
passing back the state it returned. Both give the same b_t (tested).

The paper's conclusion names the alternative: "LSTM is used here for ease of implementation,
although other time series models (e.g., Transformer) can be used".
"""

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

BELIEF_ENCODERS = ("lstm", "gru", "transformer")


class CausalTransformerEncoder(nn.Module):
    """A causal Transformer over the last ``context_length`` inputs (sliding-window attention).

    b_t reads x_{t-C+1..t} in each layer (C = ``context_length``), so over L layers the
    receptive field is L (C - 1) + 1 steps. Positions are relative: each head adds a learned
    bias per offset t - j in [0, C) to its attention logits, so the same weights apply at step 5
    and at step 5,000 of an episode.

    Inference state: per layer the keys and values of the last C - 1 steps, (B, heads, <= C-1,
    d_head) each, a rolling cache; one step costs O(C) whatever the episode's length.

    Args:
        input_dim: size of x_t. d_model: size of b_t (the belief). n_layers, n_heads: the stack.
        context_length: C, the steps each layer attends to (the current one included).
        ff_mult: width of each block's MLP, in multiples of d_model.
    """

    def __init__(
        self,
        input_dim: int,
        d_model: int,
        n_layers: int = 2,
        n_heads: int = 4,
        context_length: int = 32,
        ff_mult: int = 2,
    ):
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model ({d_model}) must be a multiple of n_heads ({n_heads}).")
        self.context_length, self.n_heads = context_length, n_heads
        self.input_proj = nn.Linear(input_dim, d_model)
        self.blocks = nn.ModuleList(
            [_Block(d_model, n_heads, context_length, ff_mult) for _ in range(n_layers)]
        )
        self.norm = nn.LayerNorm(d_model)

    def forward(self, x: Tensor, state: list | None = None) -> tuple[Tensor, list]:
        """b (B, T, d_model) for x (B, T, input_dim), continuing from ``state`` (None: a new
        episode); returns the state after the last step."""
        h = F.linear(x, self.input_proj.weight, self.input_proj.bias)
        new_state = []
        for i, block in enumerate(self.blocks):
            h, cache = block(h, None if state is None else state[i])
            new_state.append(cache)
        return F.layer_norm(h, self.norm.normalized_shape, self.norm.weight, self.norm.bias), new_state


class _Block(nn.Module):
    """Pre-norm Transformer block with sliding-window causal attention and relative biases."""

    def __init__(self, d_model: int, n_heads: int, context_length: int, ff_mult: int):
        super().__init__()
        self.n_heads, self.d_head, self.context_length = n_heads, d_model // n_heads, context_length
        self.norm1, self.norm2 = nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)
        # bias[h, offset]: added to the logit of query t attending key t - offset.
        self.relative_bias = nn.Parameter(torch.zeros(n_heads, context_length))
        self.ff = nn.Sequential(
            nn.Linear(d_model, ff_mult * d_model), nn.ReLU(), nn.Linear(ff_mult * d_model, d_model)
        )

    def forward(self, h: Tensor, cache: tuple[Tensor, Tensor] | None) -> tuple[Tensor, tuple]:
        if h.shape[1] == 1:
            return self.step(h, cache)
        B, T, _ = h.shape
        q, k, v = (
            self.qkv(self.norm1(h)).view(B, T, 3, self.n_heads, self.d_head).permute(2, 0, 3, 1, 4)
        )  # each (B, heads, T, d_head)
        past = 0 if cache is None else cache[0].shape[2]
        if cache is not None:
            k, v = torch.cat([cache[0], k], dim=2), torch.cat([cache[1], v], dim=2)
        # Query i (absolute past + i) against key j: offset past + i - j.
        offset = past + torch.arange(T, device=h.device)[:, None] - torch.arange(past + T, device=h.device)
        inside = (offset >= 0) & (offset < self.context_length)
        bias = self.relative_bias[:, offset.clamp(0, self.context_length - 1)]  # (heads, T, past + T)
        mask = bias.masked_fill(~inside, -math.inf)
        attended = F.scaled_dot_product_attention(q, k, v, attn_mask=mask.unsqueeze(0))
        h = h + self.out(attended.transpose(1, 2).reshape(B, T, -1))
        h = h + self.ff(self.norm2(h))
        return h, self._keep(k, v)

    def step(self, h: Tensor, cache: tuple[Tensor, Tensor] | None) -> tuple[Tensor, tuple]:
        """One step at inference, h (B, 1, d_model): the maths of `forward` for T = 1, the one
        query against every cached key (offsets past, ..., 0). Written with functional calls
        and batched matmuls: at batch 1, nn.Module's call overhead and the fused attention
        kernel's set-up were a fifth of the step's cost."""
        B, nh, d = h.shape[0], h.shape[0] * self.n_heads, self.d_head
        x = F.layer_norm(h, self.norm1.normalized_shape, self.norm1.weight, self.norm1.bias)
        q, k, v = F.linear(x, self.qkv.weight, self.qkv.bias).view(B, 3, self.n_heads, 1, d).unbind(1)
        if cache is not None:
            k, v = torch.cat([cache[0], k], dim=2), torch.cat([cache[1], v], dim=2)
        keys = k.shape[2]
        bias = self.relative_bias[:, :keys].flip(-1)[None].expand(B, -1, -1).reshape(nh, 1, keys)
        logits = torch.baddbmm(
            bias, q.reshape(nh, 1, d), k.reshape(nh, keys, d).transpose(1, 2), alpha=d**-0.5
        )
        attended = torch.bmm(torch.softmax(logits, dim=-1), v.reshape(nh, keys, d)).view(B, 1, -1)
        h = h + F.linear(attended, self.out.weight, self.out.bias)
        x = F.layer_norm(h, self.norm2.normalized_shape, self.norm2.weight, self.norm2.bias)
        inner, outer = self.ff[0], self.ff[2]
        h = h + F.linear(F.relu(F.linear(x, inner.weight, inner.bias)), outer.weight, outer.bias)
        return h, self._keep(k, v)

    def _keep(self, k: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        """The cache for the next step: the keys and values of the last C - 1 steps (the next
        query attends to these and to itself)."""
        keep = self.context_length - 1
        return (k[:, :, -keep:], v[:, :, -keep:]) if keep else (k[:, :, :0], v[:, :, :0])


def burn_in_state(encoder: nn.RNNBase, x: Tensor, valid: Tensor) -> Tensor | tuple[Tensor, Tensor]:
    """The state of a recurrent ``encoder`` (LSTM or GRU) after it reads each row's valid steps.

    Args:
        x: (B, N, I) inputs, the N steps before each training window.
        valid: (B, N) bool, True on real frames: a run ending at step N - 1 (shorter, or empty,
            for a window near its episode's start).

    Returns the state as the encoder returns it, (h, c) or h, each (1, B, H); zeros, the state
    at an episode's start, where a row has no valid step.
    """
    B, N, _ = x.shape
    n_valid = valid.sum(1)
    # Move each run to the front of its row: packed sequences start at step 0.
    source = (torch.arange(N, device=x.device)[None] + (N - n_valid)[:, None]).clamp(max=N - 1)
    x = torch.gather(x, 1, source[..., None].expand_as(x))
    packed = nn.utils.rnn.pack_padded_sequence(
        x, n_valid.clamp(min=1).cpu(), batch_first=True, enforce_sorted=False
    )
    _, state = encoder(packed)
    started = (n_valid > 0).to(x.dtype)[None, :, None]
    return tuple(s * started for s in state) if isinstance(state, tuple) else state * started


def make_belief_encoder(kind: str, input_dim: int, belief_dim: int, **transformer) -> nn.Module:
    """B_phi of the given kind ('lstm', 'gru' or 'transformer'); ``transformer``: the keyword
    arguments of `CausalTransformerEncoder` (n_layers, n_heads, context_length)."""
    if kind == "lstm":
        return nn.LSTM(input_dim, belief_dim, batch_first=True)
    if kind == "gru":
        return nn.GRU(input_dim, belief_dim, batch_first=True)
    if kind == "transformer":
        return CausalTransformerEncoder(input_dim, belief_dim, **transformer)
    raise ValueError(f"Unknown belief encoder {kind!r}; choose one of {', '.join(BELIEF_ENCODERS)}.")
