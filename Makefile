# One command to set up and run the main job, one to set up and run the tests.
# Both install whatever is missing first (scripts/setup.sh is idempotent).

VENV ?= .venv
OUT ?= results/demo
export MUJOCO_GL ?= egl

.PHONY: setup demo test lint format

setup:
	bash scripts/setup.sh

# The main job: DrQ and SMuCo side by side on cartpole-swingup (cpu preset, one core each,
# DEMO_FRAMES frames, an evaluation every 5k), then their learning curves.
DEMO_FRAMES ?= 10000
demo: setup
	$(VENV)/bin/harness run --algo drq,smuco --task dmc/cartpole-swingup --preset cpu --seeds 1 \
		--frames $(DEMO_FRAMES) --set eval_every_frames=5000 --executor local --threads 1 --out $(OUT)
	$(VENV)/bin/harness plot $(OUT) --figure 4 --out $(OUT)/figures
	@echo "evaluation curves: $(OUT)/drq/dmc/cartpole-swingup/seed_0/eval.csv,"
	@echo "  $(OUT)/smuco/dmc/cartpole-swingup/seed_0/eval.csv and the figure in $(OUT)/figures/"

test: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports
	$(VENV)/bin/python -m pytest -q

lint:
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports

format:
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .
