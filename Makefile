# Shortcuts for the repository's commands; each works on a fresh clone.
#
#   make main      the main job: a transfer-function fit on the CT head (bash scripts/main.sh)
#   make test      the test suite (bash scripts/test.sh; ARGS="-q -m 'not slow'" to pass options)
#   make docs      the documentation site, mkdocs build --strict, into site/
#   make serve     the documentation with live reload at http://127.0.0.1:8000
#   make figures   regenerate every picture and table of the docs (docs/figures/make.py;
#                  PARTS=gallery,fit to run some parts only)
#   make clean-docs  remove site/

PYTHON := .venv/bin/python
export NO_MKDOCS_2_WARNING := 1

.PHONY: main test docs serve figures venv docs-deps clean-docs

main:
	bash scripts/main.sh

test:
	bash scripts/test.sh $(ARGS)

# .venv with the project installed (scripts/setup.sh: libLLVM, venv, pip install -e .[test]).
venv:
	@if [ ! -x $(PYTHON) ] || [ ! -f .venv/.dvr-installed ]; then bash scripts/setup.sh; fi

# The docs tools are the "docs" extra; install them into .venv when they are missing.
docs-deps: venv
	@$(PYTHON) -c "import mkdocs, mkdocstrings, mkdocstrings_handlers.python, material" 2>/dev/null \
		|| $(PYTHON) -m pip install -q -e ".[docs]"

docs: docs-deps
	$(PYTHON) -m mkdocs build --strict --site-dir site

serve: docs-deps
	$(PYTHON) -m mkdocs serve

figures: venv
	$(PYTHON) docs/figures/make.py $(if $(PARTS),--only $(PARTS))

clean-docs:
	rm -rf site
