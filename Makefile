# Two commands (README quick start):  make example   |   make test
.PHONY: install example test

install:
	bash scripts/install.sh

example: install
	bash scripts/example.sh

test: install  # the fast tests; .ci/run runs all of them (and ruff)
	bash scripts/test.sh -m "not slow"
