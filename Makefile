# seqpgm: `make demo` runs the main jobs on built-in data, `make test` the test suite.
# Both create the virtual environment in .venv when it is missing. torch==2.13.0 is installed
# first and on its own, so that the project's torch range never pulls a different build.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.seqpgm-installed
PYTEST_ARGS ?=

.PHONY: install test lint demo bench mutation clean

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[all,dev,ray]'
	touch $(STAMP)

install: $(STAMP)

lint: install
	$(VENV)/bin/ruff check src tests benchmarks tools
	$(VENV)/bin/ruff format --check src tests benchmarks tools

test: install lint
	$(PY) -m pytest $(PYTEST_ARGS)

demo: install
	$(VENV)/bin/seqpgm demo --out demo-out

bench: install
	@for script in benchmarks/*.py; do echo "# $$script" >&2; $(PY) $$script || exit 1; done

# Mutation testing of the files listed in pyproject.toml [tool.mutmut] (long; not part of CI).
# Whole files, except base.py and sa.py, of which the return and advantage code: the rollout
# loop with its bootstraps, the two advantage streams and the values they are built from;
# options.py is the per-env option state (reset at episode start, checkpoint, predict).
# Prints the kill rate per file; docs/testing.md says how to read it.
MUTANTS := 'seqpgm.rl.losses.*' 'seqpgm.rl.normalize.*' \
	'seqpgm.rl.algos.base.xǁOnPolicyAlgorithmǁ_collect__mutmut_*' \
	'seqpgm.rl.algos.base.xǁOnPolicyAlgorithmǁ_critic_targets__mutmut_*' \
	'seqpgm.rl.algos.base.x_check_choice__mutmut_*' 'seqpgm.rl.presets.*' \
	'seqpgm.rl.algos.sa.x_skill_action_advantages__mutmut_*' \
	'seqpgm.rl.algos.sa.xǁSkillActionǁ_complete_rollout__mutmut_*' 'seqpgm.rl.algos.options.*' \
	'seqpgm.rl.option_losses.*' 'seqpgm.rl.algos._option_baseline.*' 'seqpgm.rl.algos.oc.*' \
	'seqpgm.rl.algos.ppoc.*' 'seqpgm.rl.algos.ahp.*' 'seqpgm.rl.algos.dac.*' \
	'seqpgm.rl.algos._option_gradients.*' 'seqpgm.rl.algos._backward.*' \
	'seqpgm.rl.option_nets.*' \
	'seqpgm.mrf.envelope.*' 'seqpgm.market.metrics.*' 'seqpgm.market.data.samples.*' \
	'seqpgm.market.end_to_end.*' 'seqpgm.market.synthetic.x__check_dynamics__mutmut_*' \
	'seqpgm.market.synthetic.x__regimes__mutmut_*' 'seqpgm.market.synthetic.x__switching_ar1__mutmut_*' \
	'seqpgm.market.synthetic.x__pull__mutmut_*' 'seqpgm.market.synthetic.x__pulled__mutmut_*'
mutation: install
	$(PY) -m pip install --quiet 'mutmut==3.8.1'
	rm -rf mutants
	$(VENV)/bin/mutmut run --max-children 2 $(MUTANTS) || true
	$(PY) tools/mutation_report.py

clean:
	rm -rf $(VENV) demo-out mutants .pytest_cache .ruff_cache
