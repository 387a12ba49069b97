# Two commands do all the set-up on a fresh machine: `make test` and `make reports`.
# Both build .venv when it is missing or when requirements.lock / pyproject.toml changed.
PY      := .venv/bin/python
STAMP   := .venv/.installed
CORES   ?= 2
PROFILE ?= tiny

.PHONY: test reports foundation venv clean-results

venv: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, by its exact version: pip takes the CPU wheel on this disk (never torchvision).
	# Byte-compiled at install: where PYTHONDONTWRITEBYTECODE is set, as here, --no-compile would
	# make every process compile every module it imports again (the suite took 18.5 min, not 9).
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -r requirements.lock
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(STAMP)

test: $(STAMP)
	.venv/bin/ruff check src tests benchmarks
	$(PY) -m pytest

reports: $(STAMP)
	.venv/bin/snakemake --cores $(CORES) --config profile=$(PROFILE) -- reports/all

# Rebuild the profile's foundation from scratch (tokenizer, towers, language models, Step I models,
# data checks) and ship it into foundation/$(PROFILE)/ with its manifest (commit the folder), timed:
# snakemake --forceall --config profile=$(PROFILE) shipped_foundation=false -- foundation/$(PROFILE)/manifest.json,
# its output in benchmarks/results/foundation_$(PROFILE).log, its record foundation_$(PROFILE).json.
foundation: $(STAMP)
	$(PY) benchmarks/dag_bench.py --foundation --profile $(PROFILE) --cores $(CORES)

clean-results:
	rm -rf results/$(PROFILE) reports/$(PROFILE)
