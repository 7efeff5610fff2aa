# One-command set-up and entry points. `make test` and `make demo` work on a fresh machine:
# they create .venv, install torch (CPU build, first) and the package, and provide a Vulkan
# device SAPIEN accepts (scripts/setup_vulkan.sh), then run.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
TORCH  := torch==2.13.0

.PHONY: setup vulkan test test-fast demo oracle-all premise pretrain-vla clean

setup: $(STAMP) vulkan

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH)
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $(STAMP)

vulkan: $(STAMP)
	bash scripts/setup_vulkan.sh $(BIN)/python

test: setup
	$(BIN)/python -m pytest

test-fast: setup
	$(BIN)/python -m pytest -m "not slow"

demo: setup
	$(BIN)/sarl eval method=prompt_oracle vla=flow task=SARL-RightPlateAndBin-v1 eval.num_evaluations=3 video.enabled=true out=outputs/demo

oracle-all: setup
	$(BIN)/sarl oracle task=all eval.num_evaluations=20 out=outputs/oracle-all

# The VLA layer's premise table: zero-shot vs prompt-oracle, SkillVLA vs FlowVLA, 50 episodes each.
PREMISE := docs/results/premise
premise: setup
	for m in zero_shot prompt_oracle; do for v in skill flow; do \
	  $(BIN)/sarl eval method=$$m vla=$$v task=all eval.num_evaluations=50 seed=0 out=$(PREMISE)/$$m-$$v || exit 1; \
	done; done
	$(BIN)/python scripts/premise_table.py $(PREMISE)

# Re-make the shipped FlowVLA checkpoint (28 min on 2 CPU cores, measured).
pretrain-vla: setup
	$(BIN)/sarl pretrain-vla seed=0 out=outputs/pretrain_vla
	cp outputs/pretrain_vla/flow_vla.safetensors sarl_torchrl/vla/checkpoints/flow_vla.safetensors

clean:
	rm -rf $(VENV) outputs .pytest_cache
