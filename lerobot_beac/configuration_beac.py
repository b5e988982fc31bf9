"""Configuration of the BEAC policy (``--policy.type=beac``) and of its comparison methods.

One policy type covers the seven methods of the paper's comparison table through three
switches; `configs/` has a training config for each:

| method          | use_belief | use_mode_switching | beta (future) | gamma (past) |
|-----------------|------------|--------------------|---------------|--------------|
| Ours            | True       | True               | > 0           | > 0          |
| Ours w/o past   | True       | True               | > 0           | 0            |
| Ours w/o future | True       | True               | 0             | > 0          |
| Ours w/o reg    | True       | True               | 0             | 0            |
| BC w/ switch    | False      | True               | 0             | 0            |
| BC w/ belief    | True       | False              | 0             | 0            |
| BC              | False      | False              | 0             | 0            |
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode
from lerobot.configs.policies import PreTrainedConfig
from lerobot.optim.optimizers import AdamConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_beac.belief_encoders import BELIEF_ENCODERS
from lerobot_beac.dataset import BINARY_MODE_NAMES, FIRST_EXTRA_MODE, MODE_KEY
from lerobot_beac.exploration import SweepExplorationConfig, exploration_spec

logger = logging.getLogger(__name__)

WINDOW_LOADERS = ("table", "lerobot")


def invalid(message: str) -> ValueError:
    """The error for a bad setting, logged as it is made.

    lerobot-train's parser (draccus) replaces a ValueError raised while it builds the config by
    "Couldn't instantiate class BEACConfig using the given arguments", so the reason would never
    reach the terminal; logging it first shows it there, just above draccus's line.
    """
    logger.error("Invalid BEAC setting: %s", message)
    return ValueError(message)


@PreTrainedConfig.register_subclass("beac")
@dataclass
class BEACConfig(PreTrainedConfig):
    """BEAC: Belief Exploration-Action Cloning.

    The defaults are the paper's simulation setting: LSTM belief of 64 units, k = 10, MLP heads
    and decoders with hidden layers of 64 units.

    Method switches (see the module docstring for the paper's seven methods):
        use_belief: encode the history (o_{<=t}, a_{<t}) into b_t with the LSTM B_phi. False: the
            heads read the current observation o_t alone (BC, BC w/ switch).
        use_mode_switching: learn pi_lambda(c_t | b_t) and run the exploration policy whenever it
            predicts c_t = 0; L_action then covers the task-oriented steps only. False: imitate
            every action, exploration included (BC, BC w/ belief).

    Losses, L_total = L_action + alpha L_mode + beta L_future + gamma L_past:
        k: horizon of the future and past decoders, G_eta(b_t, a_{t:t+k-1}) -> o_{t+k} and
            G_nu(b_t, a_{t-k:t-1}) -> o_{t-k}. Episodes of k frames or fewer train the heads
            only (they have no target for the decoders).
        alpha: weight of the mode loss L_mode (binary cross-entropy; cross-entropy over the M
            modes when there are more than two).
        beta: weight of the future regulariser L_future; 0 removes the future decoder.
        gamma: weight of the past regulariser L_past; 0 removes the past decoder.

    Belief encoder B_phi (`lerobot_beac.belief_encoders`):
        belief_encoder: "lstm" (the paper's), "gru", or "transformer" (causal, sliding-window
            attention over the last ``transformer_context`` steps, relative position biases,
            ``transformer_layers`` pre-norm blocks of ``transformer_heads`` heads; its cost per
            step at inference stays bounded however long the episode).

    Sizes:
        belief_dim: size of b_t (the LSTM/GRU state, the Transformer's width).
        hidden_dim: width of the hidden layers of every MLP (mode head: 1 layer, action head:
            2 layers, decoders: 1 layer).

    Inference:
        mode_threshold: c_t = 1 when pi_lambda(c_t = 1 | b_t) >= mode_threshold (two modes; with
            more, c_t is the most probable mode).
        exploration: parameters of the sweep exploration policy
            (`lerobot_beac.exploration.SweepExplorationConfig`); must be those the data was
            recorded with (beac-record keeps them in `meta/beac_recording.json`).
        exploration_table: instead of the sweep, an explicit feed-forward exploration policy: a
            list of actions (each of the dataset's action size), cycled through in order.

    Training windows:
        train_window: None (the default, the paper's setting): every sampled frame brings its
            whole episode, and the belief starts from the episode's first step. L: the L steps
            from the sampled frame on, the LSTM starting from a zero state at the window's start
            (as robomimic's BC-RNN trains with its ``seq_length``); memory and time per step then
            do not grow with the episode length. The decoders' targets t + k and t - k must lie
            inside the window, so L must exceed k when they are used.
        burn_in: with train_window, the N steps before each window are run through the belief
            encoder without gradient to warm its state, as R2D2 does, so that a window mid-episode
            starts from a belief that has seen its history (fewer at an episode's start; 0, the
            default: from a zero state). The losses cover the window only. Recurrent encoders
            (lstm, gru) only: the Transformer has no recurrent state to warm.
        window_loader: who builds the train_window windows. "table" (the default): BEAC's
            preprocessor, from LeRobot's memory-mapped Arrow files (no per-frame formatting).
            "lerobot": LeRobot's own loader, through delta_timestamps (``range(-burn_in, L)``),
            the same windows and losses (tested), slower per sample. Streaming
            (``--dataset.streaming=true``) works with the table on a local dataset and
            ``--num_workers`` >= 1; LeRobot's streaming loader cannot window the (1,) mode
            label itself (it stacks Python floats), nor stream with num_workers=0 (it splits the
            stream into num_workers shards).

    More than two modes (issue 9; the default is the paper's two):
        extra_exploration: the exploration policies of the modes c_t = 2, 3, ..., each a spec
            ``{"type": "probe", <parameters>}`` (`lerobot_beac.exploration.exploration_config`).
            Empty (the default): M = 2, c_t = 0 the ``exploration`` sweep, c_t = 1 the task
            head, pi_lambda a sigmoid trained with the binary cross-entropy, as in the paper.
            Otherwise M = 2 + len(extra_exploration): pi_lambda is a softmax over the M modes,
            L_mode their cross-entropy, and at test time c_t = argmax pi_lambda(c | b_t) picks the
            sweep (0), the task head (1) or exploration policy c_t - 2 of this list, each keeping
            its own phase, which advances only while it is in control. Must be what the data was
            recorded with (beac-record --probe keeps it with the dataset).
        mode_names: what each value of c_t means, e.g. ``["sweep", "task", "probe"]``; None (the
            default) fills in ``["exploration", "task"]`` for two modes, the recording's names
            (sweep, task, then each extra policy's type) for more. Checked against the dataset's.

    Data:
        mode_key: the dataset feature holding the mode label c_t (float 0/1, or 0, ..., M - 1 with
            more modes; shape (1,)). It is a training target, never a network input.

    Optimisation (Adam): optimizer_lr, optimizer_weight_decay, optimizer_grad_clip_norm.
    """

    # Method switches.
    use_belief: bool = True
    use_mode_switching: bool = True
    # Loss weights and the regularisation horizon.
    k: int = 10
    alpha: float = 1.0
    beta: float = 1.0
    gamma: float = 1.0
    # Belief encoder.
    belief_encoder: str = "lstm"
    transformer_layers: int = 2
    transformer_heads: int = 4
    transformer_context: int = 32
    # Network sizes.
    belief_dim: int = 64
    hidden_dim: int = 64
    # Inference.
    mode_threshold: float = 0.5
    exploration: dict = field(default_factory=lambda: SweepExplorationConfig().to_dict())
    exploration_table: list[list[float]] | None = None
    # Training windows: None = whole episodes.
    train_window: int | None = None
    burn_in: int = 0
    window_loader: str = "table"
    # More than two modes: c_t = 2, 3, ... run these exploration policies (empty: the paper's two modes).
    extra_exploration: list[dict] = field(default_factory=list)
    mode_names: list[str] | None = None
    # Data.
    mode_key: str = MODE_KEY

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    # Optimisation.
    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0

    def __post_init__(self):
        super().__post_init__()
        if self.k < 1:
            raise invalid(f"k must be >= 1, got {self.k}.")
        for name in ("alpha", "beta", "gamma"):
            if getattr(self, name) < 0:
                raise invalid(f"{name} must be >= 0, got {getattr(self, name)}.")
        if not self.use_belief and (self.beta > 0 or self.gamma > 0):
            raise invalid(
                "The future/past regularisers act on the belief state: with use_belief=false set "
                f"beta=0 and gamma=0 (got beta={self.beta}, gamma={self.gamma})."
            )
        if self.belief_encoder not in BELIEF_ENCODERS:
            raise invalid(
                f"belief_encoder must be one of {', '.join(BELIEF_ENCODERS)}, got {self.belief_encoder!r}."
            )
        if self.belief_encoder == "transformer":
            for name in ("transformer_layers", "transformer_heads", "transformer_context"):
                if getattr(self, name) < 1:
                    raise invalid(f"{name} must be >= 1, got {getattr(self, name)}.")
            if self.belief_dim % self.transformer_heads:
                raise invalid(
                    f"belief_dim ({self.belief_dim}) must be a multiple of transformer_heads "
                    f"({self.transformer_heads}): each head gets belief_dim / heads channels."
                )
        if not 0.0 < self.mode_threshold < 1.0:
            raise invalid(f"mode_threshold must be in (0, 1), got {self.mode_threshold}.")
        try:
            SweepExplorationConfig.from_dict(self.exploration)  # fails early on bad parameters
        except ValueError as err:
            raise invalid(str(err)) from err
        if self.exploration_table is not None and (
            len(self.exploration_table) == 0 or len({len(a) for a in self.exploration_table}) != 1
        ):
            raise invalid("exploration_table must be a non-empty list of actions of one size.")
        self._check_modes()
        if self.train_window is not None:
            if self.train_window < 1:
                raise invalid(f"train_window must be None (whole episodes) or >= 1, got {self.train_window}.")
            if (self.uses_future or self.uses_past) and self.train_window <= self.k:
                raise invalid(
                    f"train_window ({self.train_window}) must be longer than k ({self.k}): the future and "
                    "past decoders' targets must lie inside the window."
                )
        if self.burn_in < 0:
            raise invalid(f"burn_in must be >= 0, got {self.burn_in}.")
        if self.burn_in and self.train_window is None:
            raise invalid(
                f"burn_in ({self.burn_in}) warms the belief before a training window: set --policy.train_window "
                "too (whole episodes already start from the episode's first step)."
            )
        if self.burn_in and self.belief_encoder not in ("lstm", "gru"):
            raise invalid(
                f"burn_in warms a recurrent state, and the {self.belief_encoder!r} belief encoder has none "
                "(use belief_encoder=lstm or gru, or burn_in=0)."
            )
        if self.window_loader not in WINDOW_LOADERS:
            raise invalid(
                f"window_loader must be one of {', '.join(WINDOW_LOADERS)}, got {self.window_loader!r}."
            )
        if self.window_loader == "lerobot" and self.train_window is None:
            raise invalid(
                "window_loader=lerobot builds train_window-step windows with LeRobot's delta_timestamps: set "
                "--policy.train_window (whole episodes have no fixed length to ask LeRobot for)."
            )

    def _check_modes(self) -> None:
        """Spell out the extra exploration policies and the mode names (for more than two modes)."""
        try:
            self.extra_exploration = [exploration_spec(spec) for spec in self.extra_exploration]
        except ValueError as err:
            raise invalid(f"extra_exploration: {err}") from err
        if self.mode_names is None:
            self.mode_names = (
                list(BINARY_MODE_NAMES)
                if self.num_modes == 2
                else ["sweep" if self.exploration_table is None else "table", "task"]
                + [spec["type"] for spec in self.extra_exploration]
            )
        self.mode_names = list(self.mode_names)
        if len(self.mode_names) != self.num_modes or len(set(self.mode_names)) != self.num_modes:
            raise invalid(
                f"mode_names must name each of the {self.num_modes} modes once (c_t = 0, 1"
                f"{', 2, ...' if self.num_modes > 2 else ''}), got {self.mode_names}."
            )
        if self.num_modes > 2 and not self.use_mode_switching:
            raise invalid(
                "extra_exploration needs mode switching: the BC variants (use_mode_switching=false) imitate "
                "every step and run no exploration policy. Drop --policy.extra_exploration."
            )

    @property
    def num_modes(self) -> int:
        """M: the sweep (c_t = 0), the task head (c_t = 1) and the extra exploration policies."""
        return FIRST_EXTRA_MODE + len(self.extra_exploration)

    @property
    def uses_future(self) -> bool:
        return self.use_belief and self.beta > 0

    @property
    def uses_past(self) -> bool:
        return self.use_belief and self.gamma > 0

    @property
    def min_episode_length(self) -> int:
        """Shortest episode with a target for the decoders (t+k or t-k inside it); shorter
        episodes train the heads only, and a dataset with none this long is refused."""
        return self.k + 1 if (self.uses_future or self.uses_past) else 1

    # ------------------------------------------------------------------ LeRobot contract
    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        """Keep o_t = observation.state as the only input; the mode label is a target."""
        if OBS_STATE not in self.input_features:
            raise ValueError(
                f"BEAC needs a '{OBS_STATE}' input feature (the observation o_t); got {sorted(self.input_features)}."
            )
        if ACTION not in self.output_features:
            raise ValueError(f"BEAC needs an '{ACTION}' output feature; got {sorted(self.output_features)}.")
        if len(self.input_features[OBS_STATE].shape) != 1:
            raise ValueError(
                f"'{OBS_STATE}' must be a vector, got shape {self.input_features[OBS_STATE].shape}."
            )
        unused = sorted(k for k in self.input_features if k not in (OBS_STATE, self.mode_key))
        if unused:
            logger.warning("BEAC reads only '%s'; ignoring the input features %s.", OBS_STATE, unused)
        self.input_features = {OBS_STATE: self.input_features[OBS_STATE]}
        if self.exploration_table is not None and len(self.exploration_table[0]) != self.action_dim:
            raise ValueError(
                f"exploration_table actions have {len(self.exploration_table[0])} values but the dataset's "
                f"actions have {self.action_dim}."
            )
        if self.exploration_table is None and self.use_mode_switching and self.action_dim < 3:
            raise ValueError(
                f"The sweep exploration policy moves in X, Y, Z but the actions have {self.action_dim} values; "
                "give an explicit --policy.exploration_table."
            )

    @property
    def obs_dim(self) -> int:
        return self.input_features[OBS_STATE].shape[0]

    @property
    def action_dim(self) -> int:
        return self.output_features[ACTION].shape[0]

    # Whole episodes and windows are assembled by the preprocessor (`BEACEpisodeWindowStep`)
    # from each sampled frame, so LeRobot's loader yields single frames, its fast path; with
    # window_loader=lerobot it builds the windows, burn-in included, itself.
    @property
    def observation_delta_indices(self) -> list[int] | None:
        if self.window_loader == "lerobot":
            return list(range(-self.burn_in, self.train_window))
        return None

    @property
    def action_delta_indices(self) -> list[int] | None:
        return self.observation_delta_indices

    @property
    def reward_delta_indices(self) -> None:
        return None
