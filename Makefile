# gridnav-harness: every target creates the virtual environment it needs.
VENV    ?= .venv
PY      := $(VENV)/bin/python
HARNESS := $(VENV)/bin/harness
STAMP   := $(VENV)/.installed
# The CPU wheel of torch lies on disk; a bare 'torch' requirement would pull a CUDA build of several GB.
TORCH   ?= torch==2.13.0

.PHONY: install test lint docs smoke engines sweep-m1 sweep-m2 compare-m1 compare-m2 report tensorboard dashboard bench ablation audit audit-m1 audit-m2 audit-grid audit-tables audit-report crosscheck sota sota-m1 sota-m2 sota-tuned-m1 sota-tuned-m2 sota-qlearning tune-sota dynamic world3d clean

install: $(STAMP)

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "$(TORCH)"
	$(PY) -m pip install --quiet -e '.[test,bench,video,dashboard,zoo,docs]'
	touch $@

# Test processes (pytest-xdist): most of the suite's time is sweeps in subprocesses waiting on a kill, a grace
# period or a stopped server, so two test processes on 2 cores overlap those waits.
TEST_WORKERS ?= 2
test: install
	$(PY) -m ruff check .
	$(MKDOCS_BUILD)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist worksteal

lint: install
	$(PY) -m ruff check .

# The documentation site (mkdocs.yml, docs/): --strict fails on a broken link, anchor or page; make test builds it too.
MKDOCS_BUILD := NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict --quiet --site-dir site
docs: install  ## the documentation site into site/ (open site/index.html, or: mkdocs serve)
	$(MKDOCS_BUILD)

clean:
	rm -rf $(VENV) runs site .pytest_cache .ruff_cache

# --- the main jobs -----------------------------------------------------------------------------------------
# auto: the cores this process may use (harness sweep --workers auto)
WORKERS ?= auto
SWEEP_CMD := $(HARNESS) sweep --workers $(WORKERS)

sweep-m1: install  ## the paper's Table 3 beside ours: runs/sweep-m1/trend_table.md and report.md
	$(SWEEP_CMD) sweeps/m1.yaml
	$(HARNESS) report runs/sweep-m1

sweep-m2: install  ## the paper's Table 4 beside ours: runs/sweep-m2/
	$(SWEEP_CMD) sweeps/m2.yaml
	$(HARNESS) report runs/sweep-m2

compare-m1: install  ## section 4.4: proposed DQN vs classic DQN vs Q-learning vs planner on M1
	$(SWEEP_CMD) sweeps/compare-m1.yaml
	$(HARNESS) report runs/compare-m1

compare-m2: install
	$(SWEEP_CMD) sweeps/compare-m2.yaml
	$(HARNESS) report runs/compare-m2

report: install  ## (re)write report.md and figures of every sweep folder under runs/
	@for d in runs/*/; do [ -f "$$d/sweep.json" ] && $(HARNESS) report "$$d" || true; done

smoke: install  ## 2 cells x 2 seeds, tiny budget, 2 workers, plus its report (CI runs it)
	$(SWEEP_CMD) sweeps/smoke.yaml --set budget.episodes=30 --out runs/smoke
	$(HARNESS) report runs/smoke

SWEEP ?= runs/sweep-m1
dashboard: install  ## optuna-dashboard on a sweep's study: make dashboard SWEEP=runs/sweep-m1 (http://127.0.0.1:8080)
	$(PY) -m harness.sweep.dashboard $(SWEEP)

# TensorBoard listens on this machine only (http://127.0.0.1:6006); HOST=0.0.0.0 on the command line opens it to
# every interface, so that anyone who can reach the machine reads every run. Set here, not taken from the
# environment: some shells hold the machine's name in HOST.
HOST := 127.0.0.1
PORT := 6006
tensorboard: install  ## TensorBoard on runs/ (every run writes its event files to runs/.../tb/); HOST=0.0.0.0 to share it
	$(VENV)/bin/tensorboard --logdir runs --host $(HOST) --port $(PORT)

ablation: install  ## the -best configs, ablations on M1 and M2 (10 seeds), random maps -> results/ablation.md
	$(SWEEP_CMD) sweeps/best.yaml && $(HARNESS) report runs/best
	$(SWEEP_CMD) sweeps/ablation-m2.yaml && $(HARNESS) report runs/ablation-m2
	$(SWEEP_CMD) sweeps/ablation-m1.yaml && $(HARNESS) report runs/ablation-m1
	$(SWEEP_CMD) sweeps/robust.yaml && $(HARNESS) report runs/robust
	$(HARNESS) analyze ablation

# The SB3 engine against the batched engine, experiments/m1.yaml and m2-best.yaml on 30 seeds each
# -> results/engines.md (Kaplan-Meier, log-rank by first_success and greedy_window, run-by-run comparison).
# 120 runs: 58 min on 2 cores (2026-12-15), three quarters of it the SB3 engine.
ENGINE_SWEEPS := m1 m2
engines: install  ## both engines on 30 seeds of m1 and m2-best -> results/engines.md
	@set -e; $(foreach m,$(ENGINE_SWEEPS),$(foreach e,sb3 batched,\
	  $(SWEEP_CMD) sweeps/engines-$(m).yaml --engine $(e) --out runs/engines-$(m)-$(e);))
	$(HARNESS) analyze engines $(foreach m,$(ENGINE_SWEEPS),$(m)=runs/engines-$(m)-sb3,runs/engines-$(m)-batched) \
	  --out results/engines.md --note "By make engines."

# Tables 3 and 4 re-run under the choice and definition that come closest to the paper's final-setting episode
# (results/audit.md, "Verdicts", from the two stages): M1 exploration floor 0.1 judged by first_success, M2
# one-hot planes judged by first_greedy_success.
CLOSEST_M1 := --set exploration.final=0.1 --set convergence.definition=first_success
CLOSEST_M2 := --set env.kwargs.encoding=onehot --set convergence.definition=first_greedy_success

audit-m1: install  ## the reproduction audit, stage 1 on M1: 16 choices x 10 seeds x 1000 episodes -> runs/audit-m1 (~70 min on 2 cores)
	-$(SWEEP_CMD) sweeps/audit-m1.yaml

audit-m2: install  ## the reproduction audit, stage 1 on M2 -> runs/audit-m2 (~70 min on 2 cores)
	-$(SWEEP_CMD) sweeps/audit-m2.yaml

audit-grid: install  ## the reproduction audit, stage 2: the two choices that moved convergence most, together, both maps (~25 min)
	-$(SWEEP_CMD) sweeps/audit-grid-m1.yaml
	-$(SWEEP_CMD) sweeps/audit-grid-m2.yaml

audit-tables: install  ## Tables 3 and 4 under the closest choice and definition (~20 min)
	-$(SWEEP_CMD) sweeps/m1.yaml $(CLOSEST_M1) --out runs/tables-m1-closest
	-$(SWEEP_CMD) sweeps/m2.yaml $(CLOSEST_M2) --out runs/tables-m2-closest

audit-tables-qlearning: install  ## Tables 3 and 4 with the learning rate read as tabular Q-learning's alpha, 10 seeds (~4 min)
	-$(SWEEP_CMD) sweeps/tables-m1-qlearning.yaml
	-$(SWEEP_CMD) sweeps/tables-m2-qlearning.yaml

audit-report: install  ## results/audit.md from the run folders of the four targets above
	$(HARNESS) analyze audit runs/audit-m1 runs/audit-m2 --grid runs/audit-grid-m1 runs/audit-grid-m2 \
	  --tables runs/tables-m1-closest runs/tables-m2-closest
	$(HARNESS) analyze audit --qlearning-tables runs/tables-m1-qlearning runs/tables-m2-qlearning \
	  --out results/audit-qlearning.md

audit: audit-m1 audit-m2 audit-grid audit-tables audit-tables-qlearning audit-report  ## the reproduction audit, all of it (~3 h on 2 cores)

# The cross-check: each of the paper's learners on each map, in the harness (a sweep) and in its independent reference
# (tests/reference/), on the same seeds (each spec's `seeds`: Q-learning 30, the DQN 20 on M1 and 10 on M2); then
# results/crosscheck.md. Measured here on 2026-12-15 (a machine about five times slower than the day before):
# Q-learning about 2 min per map and side, the DQN about 100-500 s a run, about 80 min for M1 and 40 for M2.
XC_PAIRS := m1-qlearning m2-qlearning m1-dqn m2-dqn
XC_LEARNER = $(lastword $(subst -, ,$(1)))
XC_ENV = GridNav-$(shell echo $(firstword $(subst -, ,$(1))) | tr a-z A-Z)-v0
XC_SEEDS = $(shell sed -n 's/^seeds: *//p' sweeps/crosscheck-$(1).yaml)

crosscheck: install  ## harness vs independent reference learners on both maps -> results/crosscheck.md (~2 h)
	@set -e; $(foreach p,$(XC_PAIRS),\
	  $(SWEEP_CMD) sweeps/crosscheck-$(p).yaml --out runs/crosscheck-$(p); \
	  $(HARNESS) analyze crosscheck-reference tests/reference/$(call XC_LEARNER,$(p)).py --env-id $(call XC_ENV,$(p)) \
	    --seeds $(call XC_SEEDS,$(p)) --out runs/crosscheck-ref/$(p) --workers $(WORKERS);)
	$(HARNESS) analyze crosscheck $(foreach p,$(XC_PAIRS),$(p)=runs/crosscheck-$(p),runs/crosscheck-ref/$(p)) \
	  --out results/crosscheck.md --figure results/figures/crosscheck.png --findings results/crosscheck-findings.md

sota-m1: install  ## 9 learners x 10 seeds x 15,000 environment steps on M1 -> runs/sota-m1 (~14 min)
	-$(SWEEP_CMD) sweeps/sota-m1.yaml

sota-m2: install  ## the same on M2 -> runs/sota-m2 (~13 min)
	-$(SWEEP_CMD) sweeps/sota-m2.yaml

sota-tuned-m1: install  ## the 8 tuned learners (experiments/sota/tuned/) x 10 seeds on M1 -> runs/sota-tuned-m1 (~10 min)
	-$(SWEEP_CMD) sweeps/sota-tuned-m1.yaml

sota-tuned-m2: install  ## the same on M2 -> runs/sota-tuned-m2 (~10 min)
	-$(SWEEP_CMD) sweeps/sota-tuned-m2.yaml

sota-qlearning: install  ## the tabular learners of make sota again, after the tie-break fix -> results/sota-qlearning.md (~3 min)
	-$(SWEEP_CMD) sweeps/sota-qlearning-m1.yaml
	-$(SWEEP_CMD) sweeps/sota-qlearning-m2.yaml
	-$(SWEEP_CMD) sweeps/sota-qlearning-tuned-m1.yaml
	-$(SWEEP_CMD) sweeps/sota-qlearning-tuned-m2.yaml
	$(HARNESS) analyze sota runs/sota-qlearning-m1 runs/sota-qlearning-m2 \
	  --tuned runs/sota-qlearning-tuned-m1 runs/sota-qlearning-tuned-m2 --out results/sota-qlearning.md \
	  --note "The tabular learners of results/sota.md again, after the tie-break fix (qlearning.tie_break: random), by make sota-qlearning. No other learner is re-run here (their code did not change): compare with results/sota.md, whose other rows stand."

DYNAMIC_SEEDS ?= 10
DYNAMIC_STEPS ?= 15000
DYNAMIC_SWEEPS := dynamic-m1 dynamic-m2 dynamic-generalise

dynamic: install  ## the comparison's learners with moving obstacles and on unseen maps, 10 seeds x 15,000 steps -> results/dynamic.md (~1 h on 2 cores; DYNAMIC_SEEDS=N, DYNAMIC_STEPS=N for less)
	start=$$(date +%s); \
	for sweep in $(DYNAMIC_SWEEPS); do \
	  $(SWEEP_CMD) sweeps/$$sweep.yaml --seeds $(DYNAMIC_SEEDS) --set budget.timesteps=$(DYNAMIC_STEPS); done; \
	$(HARNESS) analyze dynamic runs/dynamic-m1 runs/dynamic-m2 --generalise runs/dynamic-generalise \
	  --command-line "make dynamic$(if $(filter-out 10,$(DYNAMIC_SEEDS)), DYNAMIC_SEEDS=$(DYNAMIC_SEEDS))$(if $(filter-out 15000,$(DYNAMIC_STEPS)), DYNAMIC_STEPS=$(DYNAMIC_STEPS))" \
	  --wall-seconds $$(( $$(date +%s) - start ))

WORLD3D_SEEDS ?= 10
WORLD3D_STEPS ?= 15000
WORLD3D_SWEEPS := world3d-m1 world3d-m2 world3d-m1-dynamic world3d-m2-dynamic

world3d: install  ## the voxel worlds M1-3D and M2-3D with and without movers, 5 learners x 10 seeds x 15,000 steps -> results/world3d.md (~2 h on 2 cores; WORLD3D_SEEDS=N, WORLD3D_STEPS=N for less)
	start=$$(date +%s); \
	for sweep in $(WORLD3D_SWEEPS); do \
	  $(SWEEP_CMD) sweeps/$$sweep.yaml --seeds $(WORLD3D_SEEDS) --set budget.timesteps=$(WORLD3D_STEPS); done; \
	$(HARNESS) analyze dynamic $(foreach s,$(WORLD3D_SWEEPS),runs/$(s)) --out results/world3d.md \
	  --command-line "make world3d$(if $(filter-out 10,$(WORLD3D_SEEDS)), WORLD3D_SEEDS=$(WORLD3D_SEEDS))$(if $(filter-out 15000,$(WORLD3D_STEPS)), WORLD3D_STEPS=$(WORLD3D_STEPS))" \
	  --note "The voxel worlds of docs/world3d.md: M1-3D and M2-3D (envs/maps/m1-3d.txt, m2-3d.txt), without movers and with the two patrols of their map files; the report is the dynamic maps' one (harness analyze dynamic), so its headings say 'dynamic' for all four sweeps, the static ones included (their space-time optimum is then the static planner's), and the pooled table names each learner by its M1-3D config (paper, best, qlearning, ppo, maskable-ppo: the same learner on all four sweeps)." \
	  --wall-seconds $$(( $$(date +%s) - start ))

TUNE_SOTA := paper dqn-sb3 qrdqn ppo maskable-ppo a2c qlearning qlearning-masked
TUNE_DIRS := $(foreach l,$(TUNE_SOTA),runs/tune-sota-m2-$(l)-tune)

sota: sota-m1 sota-m2 sota-tuned-m1 sota-tuned-m2  ## all four, then results/sota.md and its figures (~47 min)
	$(HARNESS) analyze sota runs/sota-m1 runs/sota-m2 --tuned runs/sota-tuned-m1 runs/sota-tuned-m2 \
	  $(if $(wildcard $(TUNE_DIRS)),--tuning $(wildcard $(TUNE_DIRS)))

tune-sota: install  ## one equal TPE search (16 trials x 2 seeds on M2) per learner -> experiments/sota/tuned/ (~33 min)
	for learner in $(TUNE_SOTA); do \
	  $(HARNESS) tune sweeps/tune-sota/m2-$$learner.yaml --trials 16 --workers 2 || exit $$?; done
	$(HARNESS) analyze tuned-configs $(foreach l,$(TUNE_SOTA),sweeps/tune-sota/m2-$(l).yaml)

bench: install  ## every benchmark (bench/); rewrites BENCHMARKS.md and bench/growth.png (~22 min on 2 cores, bench/batched.py ~9 of them)
	$(PY) bench/run_all.py
