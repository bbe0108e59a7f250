# hjvin: every target installs what it needs on first use (a local .venv pinned by constraints.txt).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= outputs
TEST_WORKERS ?= auto
# OUT reaches recipes through the environment, quoted ("$$OUT"): a folder name is never shell
export OUT

.DEFAULT_GOAL := help
.PHONY: help install run test test-slow bench bench-recipe gpu-pack tables figures reproduce tensorboard lint clean

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	# torch first and pinned: a bare requirement would pull a multi-GB CUDA build
	$(VENV)/bin/pip install -q -c constraints.txt torch==2.13.0
	$(VENV)/bin/pip install -q -c constraints.txt -e '.[dev,slurm,search]'
	touch $(STAMP)

install: $(STAMP) ## create .venv and install hjvin with its pinned dependencies

run: $(STAMP) ## the main job: VIN then HJ-VIN on 16x16 with a detour split (1-3 minutes on 2 cores)
	$(PY) -m hjvin.train +experiment=quickstart "paths.output_dir=$$OUT"
	@$(PY) -m hjvin.figures "$$OUT/quickstart" --out "$$OUT/quickstart/figures" > /dev/null \
		&& echo "figures: $$OUT/quickstart/figures (fig_3_1_reward.png, fig_4_1_general.png, fig_4_2_detour.png)"
	@echo ""
	@echo "Paper scale, one seed (Table 4.1, ~7 min): $(PY) -m hjvin.train +experiment=case1"
	@echo "Tables 4.1 + 4.2 over 3 seeds, tables and figures (~15 min on 2 cores): make reproduce"
	@echo "Plan on a map of your own (docs/plan.md): $(PY) -m hjvin.route docs/maps/detour.txt --planner thesis-16x16-seed0"

test: $(STAMP) ## the fast test suite (about 3.5 minutes on 2 cores: one pytest worker a core)
	$(PY) -m pytest -n $(TEST_WORKERS)

test-slow: $(STAMP) ## only the slow tests (multi-process training, bigger runs)
	$(PY) -m pytest -m slow

bench: $(STAMP) ## benchmarks: data generation, training step, rollouts, the VI loop vs conv2d (a few minutes)
	$(PY) -m hjvin.bench all
	$(PY) -m hjvin.bench.step_vi

bench-recipe: $(STAMP) ## training recipes: maps per batch x lr x optimizer vs time to 95 % (~15 min)
	$(PY) -m hjvin.bench --epochs 30 --settings 8:0.005:rmsprop,8:0.002:adam,8:0.005:adam,32:0.01:adam recipe

gpu-pack: $(STAMP) ## copy Hydra and OmegaConf (pure Python) into .gpu/site for a GPU machine that has torch but no network (docs/benchmarks.md#on-a-gpu)
	rm -rf .gpu && mkdir -p .gpu/site
	cp -r $$($(PY) -c "import os, hydra, omegaconf, antlr4; print(' '.join(os.path.dirname(m.__file__) for m in (hydra, omegaconf, antlr4)))") .gpu/site/
	find .gpu -name __pycache__ -prune -exec rm -rf {} +
	@du -sh .gpu

tables: $(STAMP) ## Tables 4.1/4.2 and the sweep tables (the worst seed beside the mean) from every metrics.json under OUT (default outputs/)
	$(PY) -m hjvin.tables "$$OUT"

figures: $(STAMP) ## figures 3.1, 4.1, 4.2 and the sweep plots under OUT/figures
	$(PY) -m hjvin.figures "$$OUT"

reproduce: $(STAMP) ## the paper sweep (case1 + case2, 3 seeds), then tables and figures
	$(PY) -m hjvin.train -m +experiment=paper
	$(MAKE) tables figures OUT=outputs/paper

tensorboard: $(STAMP) ## serve TensorBoard on OUT (default outputs/) at localhost only; TB_FLAGS: more tensorboard flags
	$(VENV)/bin/tensorboard --logdir "$$OUT" $(TB_FLAGS)

lint: $(STAMP) ## ruff
	$(VENV)/bin/ruff check hjvin tests

clean: ## remove the virtual environment and caches (keeps outputs/)
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
