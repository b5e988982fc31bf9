"""BEAC: Belief Exploration-Action Cloning (the paper's "Proposed method" and Alg. 1).

`BEAC` (an `nn.Module`) owns the maths: the belief encoder B_phi, the mode-switching head
pi_lambda, the task-oriented action head pi_theta, the future and past decoders G_eta and G_nu,
and the four losses. `BEACPolicy` owns the LeRobot contract: `forward` for training on whole
episodes, and a stateful `select_action` that runs the exploration policy whenever the
predicted mode is 0.

More than two modes (``config.extra_exploration``, issue 9): c_t in {0, ..., M - 1}, 0 the
sweep, 1 the task head, m >= 2 the extra exploration policy m - 2; pi_lambda is then a softmax
over the M modes and L_mode their cross-entropy. With M = 2 (the default) everything is the
paper's, computed exactly as before.

Shapes: B batch, T time steps, D observation size, A action size, H belief size, M modes.
Observations and actions are in the preprocessor's normalised space throughout.

No ``from __future__ import annotations`` here: LeRobot introspects ``BEACPolicy.__init__``'s
``config`` annotation (``issubclass(cfg_cls, annotation)``), which must be the class itself.
"""

import math

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import NormalizerProcessorStep, TransitionKey, create_transition
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor, nn

from lerobot_beac.belief_encoders import burn_in_state, make_belief_encoder
from lerobot_beac.configuration_beac import BEACConfig
from lerobot_beac.dataset import EXPLORATION, FIRST_EXTRA_MODE, TASK
from lerobot_beac.exploration import ExplorationPolicy

# Where the preprocessor's window step marks the frames past an episode's end: (B, T), True = padding.
EPISODE_PAD_KEY = f"{OBS_STATE}_is_pad"


class MLP(nn.Sequential):
    """Linear layers with a ReLU between each two: ``MLP(in, hidden, n_hidden, out)``.

    An ``nn.Sequential`` (its parameters keep the keys "0.weight", "2.weight", ...), whose
    forward calls the layers' maths directly: at inference, one env step at batch 1, the
    per-module call overhead of the heads was a tenth of `select_action`'s cost.
    """

    def __init__(self, in_dim: int, hidden_dim: int, n_hidden: int, out_dim: int):
        layers, dim = [], in_dim
        for _ in range(n_hidden):
            layers += [nn.Linear(dim, hidden_dim), nn.ReLU()]
            dim = hidden_dim
        super().__init__(*layers, nn.Linear(dim, out_dim))
        self._linears = [layer for layer in self if isinstance(layer, nn.Linear)]

    def forward(self, x: Tensor) -> Tensor:
        *hidden, last = self._linears
        for layer in hidden:
            x = F.relu(F.linear(x, layer.weight, layer.bias))
        return F.linear(x, last.weight, last.bias)


def shift(x: Tensor, steps: int) -> Tensor:
    """x[:, t - steps] along time (dim 1), zero where that falls outside [0, T)."""
    if steps == 0:
        return x
    out = torch.zeros_like(x)
    if steps > 0:
        out[:, steps:] = x[:, :-steps]
    else:
        out[:, :steps] = x[:, -steps:]
    return out


def masked_mean(values: Tensor, weights: Tensor, per_episode: bool = False) -> Tensor:
    """Weighted mean of (B, T) values over the batch (a scalar), or over each episode ((B,));
    0 where nothing is weighted."""
    if per_episode:
        return (values * weights).sum(1) / weights.sum(1).clamp(min=1.0)
    return (values * weights).sum() / weights.sum().clamp(min=1.0)


class BEAC(nn.Module):
    def __init__(self, config: BEACConfig, obs_dim: int, action_dim: int):
        super().__init__()
        self.config = config
        k, h = config.k, config.hidden_dim
        # B_phi(b_t | o_{<=t}, a_{<t}): at step t the encoder (the paper's LSTM by default) reads (o_t, a_{t-1}).
        if config.use_belief:
            self.belief_encoder = make_belief_encoder(
                config.belief_encoder,
                obs_dim + action_dim,
                config.belief_dim,
                n_layers=config.transformer_layers,
                n_heads=config.transformer_heads,
                context_length=config.transformer_context,
            )
            belief_dim = config.belief_dim
        else:  # BC, BC w/ switch: the heads read o_t itself.
            self.belief_encoder = None
            belief_dim = obs_dim
        # pi_lambda(c_t | b_t): one hidden layer, sigmoid output (as a logit here); with M > 2
        # modes, M logits of a softmax.
        self.num_modes = config.num_modes
        mode_outputs = 1 if self.num_modes == 2 else self.num_modes
        self.mode_head = MLP(belief_dim, h, 1, mode_outputs) if config.use_mode_switching else None
        # pi_theta(a_t | b_t): two hidden layers.
        self.action_head = MLP(belief_dim, h, 2, action_dim)
        # G_eta(b_t, a_{t:t+k-1}) -> o_{t+k} and G_nu(b_t, a_{t-k:t-1}) -> o_{t-k}: one hidden layer.
        self.future_decoder = MLP(belief_dim + k * action_dim, h, 1, obs_dim) if config.uses_future else None
        self.past_decoder = MLP(belief_dim + k * action_dim, h, 1, obs_dim) if config.uses_past else None

    def encode(self, obs: Tensor, prev_action: Tensor, state=None) -> tuple[Tensor, tuple | None]:
        """b_t for every step of (B, T, D) observations and (B, T, A) previous actions a_{t-1}."""
        if self.belief_encoder is None:
            return obs, None
        belief, state = self.belief_encoder(torch.cat([obs, prev_action], dim=-1), state)
        return belief, state

    def teacher_forced_belief(
        self, obs: Tensor, action: Tensor, valid: Tensor | None = None, burn_in: int = 0
    ) -> Tensor:
        """b_t over recorded (B, T, D) observations and (B, T, A) actions; step t reads a_{t-1},
        0 at the first step and where step t-1 is padding (before an episode's start).

        ``valid`` (B, T): 1 on real frames. ``burn_in`` N: the first N steps only warm the
        encoder's state, without gradient (R2D2's burn-in); b_t is returned for the last T - N
        steps, (B, T - N, H).
        """
        prev_action = shift(action if valid is None else action * valid[..., None], 1)
        if self.belief_encoder is None:
            return obs[:, burn_in:]
        x = torch.cat([obs, prev_action], dim=-1)
        state = None
        if burn_in:
            with torch.no_grad():
                state = burn_in_state(self.belief_encoder, x[:, :burn_in], valid[:, :burn_in] > 0)
        return self.belief_encoder(x[:, burn_in:], state)[0]

    def mode_logit(self, belief: Tensor) -> Tensor:
        """Two modes: logit of pi_lambda(c_t = 1 | b_t), (B, T). M > 2 modes: the M logits of
        the softmax pi_lambda(c_t = m | b_t), (B, T, M)."""
        logits = self.mode_head(belief)
        return logits.squeeze(-1) if self.num_modes == 2 else logits

    def mode_prob(self, belief: Tensor) -> Tensor:
        """pi_lambda(c_t = 1 | b_t), (B, T), with two modes; pi_lambda(c_t = m | b_t), (B, T, M), with more."""
        logits = self.mode_logit(belief)
        return torch.sigmoid(logits) if self.num_modes == 2 else torch.softmax(logits, dim=-1)

    def choose_mode(self, mode_prob: Tensor) -> Tensor:
        """c_t from `mode_prob`, (B, T) or (B,) long: 1 where pi_lambda(c_t = 1 | b_t) >= the
        threshold (two modes); the most probable mode (M > 2)."""
        if self.num_modes == 2:
            return (mode_prob >= self.config.mode_threshold).long()
        return mode_prob.argmax(dim=-1)

    @torch.no_grad()
    def teacher_forced(self, obs: Tensor, action: Tensor) -> tuple[Tensor | None, Tensor]:
        """Predictions on recorded episodes, the belief fed the recorded a_{t-1}: `mode_prob`
        (None without mode switching) and pi_theta(b_t) (B, T, A)."""
        belief = self.teacher_forced_belief(obs, action)
        mode_prob = self.mode_prob(belief) if self.mode_head is not None else None
        return mode_prob, self.action_head(belief)

    def losses(
        self,
        obs: Tensor,
        action: Tensor,
        mode: Tensor,
        valid: Tensor,
        per_episode: bool = False,
        burn_in: int = 0,
    ) -> dict[str, Tensor]:
        """The four losses of Eq. (total loss) on whole episodes or windows, teacher-forced.

        Args:
            obs: (B, T, D) o_t.  action: (B, T, A) a_t.  mode: (B, T) c_t in {0, 1} (in {0, ..., M - 1}
                with M > 2 modes; 1 is the task-oriented action either way).
            valid: (B, T) float, 1 on real frames, 0 on padding outside an episode.
            per_episode: each loss per episode, (B,), instead of over the batch (scalars).
            burn_in: the first N steps only warm the belief (`teacher_forced_belief`); the
                losses cover the T - N steps after them.
        """
        cfg, k = self.config, self.config.k

        def mean(values, weights):
            return masked_mean(values, weights, per_episode)

        belief = self.teacher_forced_belief(obs, action, valid, burn_in)
        obs, action, mode, valid = (x[:, burn_in:] for x in (obs, action, mode, valid))
        out = {}

        # L_action: c_t ||a_t - pi_theta(b_t)||^2; the exploration steps are not imitated
        # (BC variants, without mode switching, imitate every step). With M > 2 modes the
        # weight is [c_t = 1], the task-oriented steps, which is c_t itself when c_t is 0 or 1.
        action_weight = valid * (mode == TASK) if cfg.use_mode_switching else valid
        action_error = (self.action_head(belief) - action).pow(2).sum(-1)
        out["action"] = mean(action_error, action_weight)

        # L_mode: binary cross-entropy of pi_lambda(b_t) against c_t; with M > 2 modes the
        # cross-entropy -log pi_lambda(c_t | b_t) of the softmax.
        if self.mode_head is not None:
            logits = self.mode_logit(belief)
            if self.num_modes == 2:
                nll = F.binary_cross_entropy_with_logits(logits, mode, reduction="none")
            else:
                nll = F.cross_entropy(logits.transpose(1, 2), mode.long(), reduction="none")  # (B, T)
            out["mode"] = mean(nll, valid)

        # L_future: ||o_{t+k} - G_eta(b_t, a_{t:t+k-1})||^2 where t+k is inside the episode.
        if self.future_decoder is not None:
            future_actions = torch.cat([shift(action, -j) for j in range(k)], dim=-1)
            pred = self.future_decoder(torch.cat([belief, future_actions], dim=-1))
            error = (pred - shift(obs, -k)).pow(2).sum(-1)
            out["future"] = mean(error, valid * shift(valid, -k))

        # L_past: ||o_{t-k} - G_nu(b_t, a_{t-k:t-1})||^2 where t-k >= 0.
        if self.past_decoder is not None:
            past_actions = torch.cat([shift(action, k - j) for j in range(k)], dim=-1)
            pred = self.past_decoder(torch.cat([belief, past_actions], dim=-1))
            error = (pred - shift(obs, k)).pow(2).sum(-1)
            out["past"] = mean(error, valid * shift(valid, k))

        weights = {"action": 1.0, "mode": cfg.alpha, "future": cfg.beta, "past": cfg.gamma}
        out["total"] = sum(weights[name] * value for name, value in out.items())
        return out


class BEACPolicy(PreTrainedPolicy):
    config_class = BEACConfig
    name = "beac"

    def __init__(self, config: BEACConfig, dataset_stats: dict | None = None, **kwargs):
        """
        Args:
            config: the policy configuration; its features come from the dataset.
            dataset_stats: the dataset's statistics. Used once, to express the exploration
                policy's actions in the normalised action space that the postprocessor
                un-normalises, so that they reach the env exactly as designed; the result is a
                buffer, saved with the weights.
        """
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.model = BEAC(config, config.obs_dim, config.action_dim)

        table = torch.from_numpy(
            ExplorationPolicy.for_actions(config.action_dim, config.exploration, config.exploration_table)
        )
        # pi^exploration in normalised action units, (cycle, A); NaN until stats are known.
        self.register_buffer("exploration_actions", self._normalised(table, dataset_stats))
        # With M > 2 modes, the exploration policies of c_t = 2, ..., M - 1: one table each, padded
        # to the longest cycle, (M - 2, max cycle, A); their cycle lengths, (M - 2,). Two modes
        # register nothing, so that a binary checkpoint's state_dict is unchanged.
        if config.num_modes > 2:
            tables = [
                torch.from_numpy(ExplorationPolicy.for_spec(config.action_dim, spec))
                for spec in config.extra_exploration
            ]
            longest = max(len(t) for t in tables)
            padded = torch.stack([torch.cat([t, t.new_zeros(longest - len(t), t.shape[1])]) for t in tables])
            self.register_buffer("extra_exploration_actions", self._normalised(padded, dataset_stats))
            self.register_buffer("extra_exploration_cycles", torch.tensor([len(t) for t in tables]))
        self.reset()

    def _normalised(self, actions: Tensor, dataset_stats: dict | None) -> Tensor:
        """Exploration ``actions`` (..., A) in env units, in normalised action units; NaN
        without stats (a policy to be loaded from a checkpoint, whose buffers then fill them)."""
        if dataset_stats is None or ACTION not in dataset_stats:
            return torch.full_like(actions, float("nan"))
        normalizer = NormalizerProcessorStep(
            features={ACTION: self.config.output_features[ACTION]},
            norm_map=self.config.normalization_mapping,
            stats={ACTION: dataset_stats[ACTION]},
        )
        return normalizer(create_transition(action=actions))[TransitionKey.ACTION]

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self):
        """Clear the per-episode inference state of every batch element."""
        self._belief_state = None  # the encoder's state: LSTM (h, c), GRU h, Transformer K/V cache
        self._prev_action = None  # a_{t-1}, (B, A), normalised
        self._phase = None  # exploration phase, (B,) long: advances only where c_t = 0
        self._extra_phase = None  # M > 2: phase of each extra exploration policy, (B, M - 2) long
        self.last_mode = None  # c_t chosen at the last step, (B,) long (for analysis)

    def _check_sizes(self, obs: Tensor, action: Tensor | None = None) -> None:
        for name, tensor, size in [
            (OBS_STATE, obs, self.config.obs_dim),
            (ACTION, action, self.config.action_dim),
        ]:
            if tensor is not None and tensor.shape[-1] != size:
                raise ValueError(
                    f"'{name}' has {tensor.shape[-1]} values but the policy was trained on {size}: "
                    "the data does not match the checkpoint's features."
                )

    # ------------------------------------------------------------------ training
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """L_total on a batch of whole episodes or windows: a scalar, or per episode ((B,)) with
        ``reduction="none"`` (lerobot-train's sample weighting asks for that)."""
        if reduction not in ("mean", "none"):
            raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
        obs, action = batch[OBS_STATE], batch[ACTION]
        self._check_sizes(obs, action)
        if obs.ndim != 3:
            raise ValueError(
                f"BEAC trains on whole episodes, (B, T, D) observations, but got {tuple(obs.shape)}. The "
                "episodes are assembled by the preprocessor's BEACEpisodeWindowStep from each sampled frame: "
                "build the processors with make_beac_pre_post_processors (lerobot-train does)."
            )
        valid = (~batch[EPISODE_PAD_KEY]).float()
        if self.config.use_mode_switching:
            if self.config.mode_key not in batch:
                raise KeyError(
                    f"The batch has no mode label '{self.config.mode_key}', which mode switching needs. "
                    "Record the dataset with beac-record, or train a BC variant (use_mode_switching=false)."
                )
            mode = batch[self.config.mode_key].float().reshape(valid.shape)  # LeRobot's windows: (B, T, 1)
        else:
            mode = torch.ones_like(valid)
        losses = self.model.losses(
            obs, action, mode, valid, per_episode=reduction == "none", burn_in=self.config.burn_in
        )
        return losses["total"], {
            f"loss_{name}": value.mean().item() for name, value in losses.items() if name != "total"
        }

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """a_t for each env of the batch, in normalised units (the postprocessor un-normalises).

        Alg. 1, testing phase: b_t = B_phi(o_{<=t}, a_{<t}); c_t = pi_lambda(b_t); a_t from the
        exploration policy if c_t = 0 (its phase advancing only then), from pi_theta if c_t = 1.
        With M > 2 modes, c_t = m >= 2 runs extra exploration policy m - 2, whose own phase
        advances only on its steps. The executed a_t is fed back as a_{t-1} of the next step.
        """
        obs = batch[OBS_STATE]
        self._check_sizes(obs)
        B = obs.shape[0]
        if self._prev_action is None:
            if torch.isnan(self.exploration_actions).any():
                raise RuntimeError(
                    "The exploration actions were never normalised: build the policy with dataset_stats "
                    "or load it from a checkpoint."
                )
            self._prev_action = torch.zeros(B, self.config.action_dim, device=obs.device, dtype=obs.dtype)
            self._phase = torch.zeros(B, dtype=torch.long, device=obs.device)
            if self.config.num_modes > 2:
                self._extra_phase = torch.zeros(
                    B, self.config.num_modes - FIRST_EXTRA_MODE, dtype=torch.long, device=obs.device
                )
        elif self._prev_action.shape[0] != B:
            raise ValueError(
                f"The batch has {B} envs but the episode started with {self._prev_action.shape[0]}: "
                "call policy.reset() at the start of each episode."
            )
        belief, self._belief_state = self.model.encode(
            obs[:, None], self._prev_action[:, None], self._belief_state
        )
        belief = belief[:, 0]
        task_action = self.model.action_head(belief)
        if self.model.mode_head is None:
            mode = torch.ones(B, dtype=torch.long, device=obs.device)
        elif self.config.num_modes == 2:
            # pi_lambda(c_t = 1 | b_t) >= threshold, compared as logits (sigmoid is monotonic).
            threshold = math.log(self.config.mode_threshold / (1.0 - self.config.mode_threshold))
            mode = (self.model.mode_logit(belief) >= threshold).long()
        else:
            mode = self.model.choose_mode(self.model.mode_prob(belief))
        explore_action = self.exploration_actions[self._phase % len(self.exploration_actions)].to(obs.dtype)
        action = torch.where((mode == TASK)[:, None], task_action, explore_action)
        if self.config.num_modes > 2:
            action = torch.where(
                (mode >= FIRST_EXTRA_MODE)[:, None], self._extra_exploration_action(mode), action
            )
            extra_modes = torch.arange(FIRST_EXTRA_MODE, self.config.num_modes, device=obs.device)
            self._extra_phase = ExplorationPolicy.advance(self._extra_phase, mode[:, None], extra_modes[None])
        self._phase = ExplorationPolicy.advance(self._phase, mode, EXPLORATION)
        self._prev_action = action
        self.last_mode = mode
        return action

    def _extra_exploration_action(self, mode: Tensor) -> Tensor:
        """(B, A): where c_t = m >= 2, extra exploration policy m - 2's action at its own phase
        (elsewhere that of policy 0, unused)."""
        policy = (mode - FIRST_EXTRA_MODE).clamp(min=0)  # (B,)
        rows = torch.arange(len(mode), device=mode.device)
        phase = self._extra_phase[rows, policy] % self.extra_exploration_cycles[policy]
        return self.extra_exploration_actions[policy, phase].to(self._prev_action.dtype)

    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.select_action(batch)[:, None]
