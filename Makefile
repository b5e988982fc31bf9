# Every target sets itself up: a virtual environment in .venv, created and installed on first use
# (python3.12 resolves through .python-version under pyenv; override with PYTHON=...).
PYTHON ?= python3.12
VENV ?= .venv
BIN := $(VENV)/bin
DATASET ?= outputs/datasets/invisible_push
REPO_ID ?= local/invisible_push
EPISODES ?= 100
METHOD ?= ours
TRAIN_DIR := outputs/train/$(METHOD)
export MUJOCO_GL ?= egl

.PHONY: setup demo train eval observability test lint benchmark study

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e ".[test]"
	touch $@

setup: $(VENV)/.installed

# Record $(EPISODES) scripted demonstrations into a LeRobotDataset at $(DATASET) (continuing
# an earlier run there), print the demonstrator's success rate and where the dataset is.
demo: setup
	$(BIN)/beac-record --repo-id=$(REPO_ID) --root=$(DATASET) --num-episodes=$(EPISODES) \
		$(if $(wildcard $(DATASET)/meta/info.json),--resume)

# Train one of the paper's methods (configs/$(METHOD).json, default: ours = BEAC) on the demo
# dataset with lerobot-train, then evaluate it with lerobot-eval on 50 episodes.
train: demo
	$(BIN)/lerobot-train --config_path=configs/$(METHOD).json --dataset.repo_id=$(REPO_ID) \
		--dataset.root=$(DATASET) --dataset.video_backend=pyav --output_dir=$(TRAIN_DIR)
	$(MAKE) eval

eval: setup
	$(BIN)/lerobot-eval --policy.path=$(TRAIN_DIR)/checkpoints/last/pretrained_model \
		--env.type=invisible_push --eval.n_episodes=50 --eval.batch_size=10 --output_dir=outputs/eval/$(METHOD)

# The partial-observability probe and the demonstrations figure (docs/partial_observability.md).
observability: demo
	$(BIN)/beac-observability --root=$(DATASET) --repo-id=$(REPO_ID) --out-dir=docs/figures

# The paper's simulation study (Table 3): 7 methods x 5 seeds through beac-record, lerobot-train,
# lerobot-eval and beac-offline-metrics; resumable (run again to continue). README: the others.
study: setup
	$(BIN)/beac-study run configs/studies/paper.json --out docs/study/paper --workers 2

test: setup
	$(BIN)/pytest

lint: setup
	$(BIN)/pip install -q ruff
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

benchmark: demo
	$(BIN)/python benchmarks/env_speed.py
	$(BIN)/python benchmarks/record_speed.py
	$(BIN)/python benchmarks/train_speed.py --root=$(DATASET) --repo-id=$(REPO_ID)
