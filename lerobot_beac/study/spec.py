"""A study as data: the declarative file in `configs/studies/` and the runs it expands to.

A study file is JSON::

    {
      "name": "paper",
      "description": "...",
      "methods": ["ours", "bc"],              # files configs/<method>.json
      "seeds": [1, 2, 3, 4, 5],               # lerobot-train --seed
      "dataset": {"num_demos": 100, "seed": 0, "ft_noise_std": 0.0},
      "heldout": {"num_demos": 20, "seed": 100000},
      "train": {"steps": 4000, "batch_size": 16, "policy": {"k": 10}},
      "eval": {"n_episodes": 50, "batch_size": 10, "seed_start": 200000, "ft_noise_std": null},
      "variants": [{"name": "k=3", "axis": "k", "value": 3, "train": {"policy": {"k": 3}}}],
      "paper": {"base": {"ours": {"success": [88, 7.5], "mode_accuracy": [97.4, 2.69], "action_loss": [0.87, 0.09]}}}
    }

Runs are methods x seeds x variants (one variant, the study's own settings, when none are
given). A variant overrides any of ``dataset``, ``train`` (and its ``policy`` fields) and
``eval``, and may restrict ``methods``; ``axis`` and ``value`` place it on a sensitivity axis
for the report's line plots. ``paper`` holds the paper's numbers (mean, std) per variant and
method, for the report's side-by-side tables (``base`` is the variant of a study without any). Unknown keys are errors, so a typo cannot silently change a study.

Each run has a readable id (``<variant>/<method>/seed<seed>``) and a hash of everything that
determines its result (the resolved settings and the method file's contents): a finished run
is one whose id and hash are in the results, so editing a study reruns exactly what changed,
and a run whose settings another study already trained (in the same work folder) is reused.
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
METHODS_DIR = REPO / "configs"
DEFAULT_VARIANT = "base"


class StudySpecError(ValueError):
    """A study file that cannot be run; the message names the file and the problem."""


@dataclass(frozen=True)
class DatasetSpec:
    """Demonstrations recorded by beac-record: attempt j uses env seed ``seed + j``.

    ``layout``, ``exploration`` and ``max_episode_steps`` make a task variant (beac-record's
    ``--layout``, ``--exploration``, ``--max-episode-steps``; e.g. ``gym_invisible_push.WIDE_REGION``);
    None keeps the default task. The held-out demonstrations, the policy's exploration and the
    evaluation env follow them.

    ``probe`` records three modes (beac-record ``--probe``, its `ProbeExplorationConfig`
    overrides; ``{}`` for the default probe), and the policy gets the probe as the exploration
    policy of c_t = 2. ``fold`` (with ``probe``) writes the dataset from the three-mode one with
    beac-fold-modes, e.g. ``{"probe": "task"}``: the same demonstrations, labelled with two modes.
    """

    num_demos: int = 100
    seed: int = 0
    ft_noise_std: float = 0.0
    layout: dict | None = None
    exploration: dict | None = None
    max_episode_steps: int | None = None
    probe: dict | None = None
    fold: dict | None = None

    def __post_init__(self):
        if self.fold is not None and self.probe is None:
            raise StudySpecError(
                f"'fold' needs a dataset with more than two modes: set 'probe' too ({self})."
            )

    def __hash__(self) -> int:  # dict fields: hash the JSON form
        return hash(json.dumps(asdict(self), sort_keys=True))

    @property
    def variant_settings(self) -> dict:
        return {
            name: getattr(self, name)
            for name in ("layout", "exploration", "max_episode_steps", "probe", "fold")
            if getattr(self, name) is not None
        }

    @property
    def key(self) -> str:
        """Folder name, one per distinct dataset: runs that share settings share the recording."""
        key = f"demos{self.num_demos}_seed{self.seed}_noise{self.ft_noise_std:g}"
        if self.variant_settings:
            blob = json.dumps(self.variant_settings, sort_keys=True)
            key += "_task" + hashlib.sha256(blob.encode()).hexdigest()[:8]
        return key

    def record_args(self) -> list[str]:
        args = [
            f"--num-episodes={self.num_demos}",
            f"--seed={self.seed}",
            f"--ft-noise-std={self.ft_noise_std:g}",
        ]
        if self.layout is not None:
            args.append(f"--layout={json.dumps(self.layout)}")
        if self.exploration is not None:
            args.append(f"--exploration={json.dumps(self.exploration)}")
        if self.max_episode_steps is not None:
            args.append(f"--max-episode-steps={self.max_episode_steps}")
        if self.probe is not None:
            args.append(f"--probe={json.dumps(self.probe)}")
        return args

    @property
    def source(self) -> DatasetSpec | None:
        """The recording a folded dataset is made from (None: this one is recorded itself)."""
        return replace(self, fold=None) if self.fold is not None else None

    def fold_args(self) -> list[str]:
        return [f"--fold={name}={into}" for name, into in sorted(self.fold.items())]

    @property
    def extra_exploration(self) -> list[dict]:
        """The exploration policies of the modes c_t >= 2 the dataset is labelled with."""
        if self.probe is None or "probe" in (self.fold or {}):
            return []
        return [{"type": "probe", **self.probe}]

    def heldout(self, num_demos: int, seed: int) -> DatasetSpec:
        """Held-out demonstrations of the same task and sensor."""
        return replace(self, num_demos=num_demos, seed=seed)


@dataclass(frozen=True)
class EvalSpec:
    """lerobot-eval settings. ``ft_noise_std`` None: the sensor noise of the training data;
    ``episode_length`` None: the env's step limit (200)."""

    n_episodes: int = 50
    batch_size: int = 10
    seed_start: int = 200_000
    ft_noise_std: float | None = None
    episode_length: int | None = None


@dataclass(frozen=True)
class RunSpec:
    """One training run, fully resolved: what `runner.execute_run` needs, and nothing else."""

    study: str
    variant: str
    method: str
    seed: int
    dataset: DatasetSpec
    heldout: DatasetSpec
    steps: int
    batch_size: int
    policy: dict  # --policy.<name>=<value> overrides on top of the method file
    eval: EvalSpec
    method_config: dict  # the contents of configs/<method>.json
    axis: str | None = None
    value: float | int | str | None = None

    @property
    def run_id(self) -> str:
        return f"{self.variant}/{self.method}/seed{self.seed}"

    @property
    def run_hash(self) -> str:
        """Hash of the settings alone: runs of two studies (or variants) with the same settings
        share it, and so share one training (e.g. the k ablation's k = 10 and the paper study)."""
        fields = asdict(self)
        for label in ("study", "variant", "axis", "value"):
            fields.pop(label)
        for name in ("dataset", "heldout"):  # a task variant's settings count only when set, so
            fields[name] = {
                k: v for k, v in fields[name].items() if v is not None
            }  # older runs keep their hash
        # The policy as trained: a study's override and the same value in the method file are one setting.
        method_config = fields.pop("method_config")
        fields["train_config"] = {
            **method_config,
            "policy": {**method_config.get("policy", {}), **fields.pop("policy")},
        }
        blob = json.dumps(fields, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    @property
    def eval_episode_length(self) -> int | None:
        """The evaluation's step limit: the study's, else the task variant's, else the env's."""
        return self.eval.episode_length or self.dataset.max_episode_steps

    @property
    def eval_noise(self) -> float:
        return self.dataset.ft_noise_std if self.eval.ft_noise_std is None else self.eval.ft_noise_std

    def setting(self, name: str):
        """A policy setting as trained: the override, else the method file's value."""
        return self.policy.get(name, self.method_config.get("policy", {}).get(name))


@dataclass
class StudySpec:
    name: str
    methods: list[str]
    seeds: list[int]
    dataset: DatasetSpec = field(default_factory=DatasetSpec)
    heldout: DatasetSpec = field(default_factory=lambda: DatasetSpec(num_demos=20, seed=100_000))
    steps: int | None = None  # None: the method file's
    batch_size: int | None = None
    policy: dict = field(default_factory=dict)
    eval: EvalSpec = field(default_factory=EvalSpec)
    variants: list[dict] = field(default_factory=list)
    paper: dict = field(default_factory=dict)
    description: str = ""
    source: dict = field(default_factory=dict)  # the file as read, for the output folder

    @classmethod
    def load(cls, path: str | Path) -> StudySpec:
        path = Path(path)
        try:
            raw = json.loads(path.read_text())
        except FileNotFoundError:
            raise StudySpecError(f"No study file at {path}.") from None
        except json.JSONDecodeError as err:
            raise StudySpecError(f"{path} is not valid JSON: {err}.") from None
        return cls.from_dict(raw, where=str(path))

    @classmethod
    def from_dict(cls, raw: dict, where: str = "the study") -> StudySpec:
        _check_keys(
            raw,
            {
                "name",
                "description",
                "methods",
                "seeds",
                "dataset",
                "heldout",
                "train",
                "eval",
                "variants",
                "paper",
            },
            where,
        )
        for required in ("name", "methods", "seeds"):
            if required not in raw:
                raise StudySpecError(f"{where}: '{required}' is required.")
        train = raw.get("train", {})
        _check_keys(train, {"steps", "batch_size", "policy"}, f"{where}: train")
        spec = cls(
            name=raw["name"],
            description=raw.get("description", ""),
            methods=list(raw["methods"]),
            seeds=[int(s) for s in raw["seeds"]],
            dataset=_dataset(raw.get("dataset", {}), DatasetSpec(), f"{where}: dataset"),
            heldout=_dataset(
                raw.get("heldout", {}), DatasetSpec(num_demos=20, seed=100_000), f"{where}: heldout"
            ),
            steps=train.get("steps"),
            batch_size=train.get("batch_size"),
            policy=dict(train.get("policy", {})),
            eval=_eval(raw.get("eval", {}), EvalSpec(), f"{where}: eval"),
            variants=list(raw.get("variants", [])),
            paper=dict(raw.get("paper", {})),
            source=copy.deepcopy(raw),
        )
        spec.runs(where)  # resolve everything now: errors surface before anything runs
        return spec

    def runs(self, where: str = "the study") -> list[RunSpec]:
        if not self.methods or not self.seeds:
            raise StudySpecError(f"{where}: 'methods' and 'seeds' must not be empty.")
        variants = self.variants or [{"name": DEFAULT_VARIANT}]
        runs, names = [], set()
        for variant in variants:
            vwhere = f"{where}: variant {variant.get('name', '?')!r}"
            _check_keys(variant, {"name", "axis", "value", "methods", "dataset", "train", "eval"}, vwhere)
            name = variant.get("name")
            if not name or "/" in name or name in names:
                raise StudySpecError(f"{vwhere}: each variant needs a unique 'name' without '/'.")
            names.add(name)
            train = variant.get("train", {})
            _check_keys(train, {"steps", "batch_size", "policy"}, f"{vwhere}: train")
            dataset = _dataset(variant.get("dataset", {}), self.dataset, f"{vwhere}: dataset")
            heldout = dataset.heldout(self.heldout.num_demos, self.heldout.seed)
            evaluation = _eval(variant.get("eval", {}), self.eval, f"{vwhere}: eval")
            # The policy runs the exploration policies the data was recorded with.
            from_data = {"exploration": dataset.exploration} if dataset.exploration is not None else {}
            if dataset.extra_exploration:
                from_data["extra_exploration"] = dataset.extra_exploration
            policy = {**from_data, **self.policy, **train.get("policy", {})}
            for method in variant.get("methods", self.methods):
                method_config = load_method(method, vwhere)
                steps = train.get("steps", self.steps) or method_config.get("steps")
                batch_size = train.get("batch_size", self.batch_size) or method_config.get("batch_size")
                for seed in self.seeds:
                    runs.append(
                        RunSpec(
                            study=self.name,
                            variant=name,
                            method=method,
                            seed=seed,
                            dataset=dataset,
                            heldout=heldout,
                            steps=int(steps),
                            batch_size=int(batch_size),
                            policy=policy,
                            eval=evaluation,
                            method_config=method_config,
                            axis=variant.get("axis"),
                            value=variant.get("value"),
                        )
                    )
        return runs


def heldout_key(row: dict) -> str:
    """The held-out dataset's folder of a results row (rows before ``heldout_key`` was kept: the
    default task's)."""
    if "heldout_key" in row:
        return row["heldout_key"]
    return DatasetSpec(row["heldout_episodes"], row["heldout_seed_start"], row["ft_noise_std"]).key


def load_method(method: str, where: str) -> dict:
    path = METHODS_DIR / f"{method}.json"
    if not path.is_file():
        known = sorted(p.stem for p in METHODS_DIR.glob("*.json"))
        raise StudySpecError(f"{where}: unknown method {method!r}; the method files in configs/ are {known}.")
    return json.loads(path.read_text())


def _check_keys(raw: dict, allowed: set[str], where: str) -> None:
    if not isinstance(raw, dict):
        raise StudySpecError(f"{where}: expected a JSON object, got {type(raw).__name__}.")
    unknown = set(raw) - allowed
    if unknown:
        raise StudySpecError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}.")


def _dataset(raw: dict, base: DatasetSpec, where: str) -> DatasetSpec:
    _check_keys(raw, set(DatasetSpec.__dataclass_fields__), where)
    spec = DatasetSpec(**{**asdict(base), **raw})
    if spec.num_demos < 1 or spec.ft_noise_std < 0:
        raise StudySpecError(f"{where}: num_demos must be >= 1 and ft_noise_std >= 0, got {spec}.")
    return spec


def _eval(raw: dict, base: EvalSpec, where: str) -> EvalSpec:
    _check_keys(raw, set(EvalSpec.__dataclass_fields__), where)
    spec = EvalSpec(**{**asdict(base), **raw})
    if spec.n_episodes < 1 or spec.batch_size < 1:
        raise StudySpecError(f"{where}: n_episodes and batch_size must be >= 1, got {spec}.")
    return spec
