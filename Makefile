# The two set-up commands of the README. Each builds or reuses the cached .venv first.
PROFILE ?= cpu

.PHONY: reproduce test
reproduce:  ## run the main job: every notebook through papermill at PROFILE (default cpu)
	bash scripts/bootstrap
	.venv/bin/robustvla reproduce --profile $(PROFILE)

test:  ## run the tests (pytest + every notebook at profile=smoke), as CI does
	bash scripts/run_tests
