# One command to set up and run the main job, one to set up and run the tests.
# Both install whatever is missing first (scripts/setup.sh is idempotent).

VENV ?= .venv
OUT ?= results/demo
export MUJOCO_GL ?= egl

.PHONY: setup demo test lint format

setup:
	bash scripts/setup.sh

# The main job: DrQ on cartpole-swingup, 2 seeds, one per core, DEMO_FRAMES frames of the cpu
# preset with 32-pixel images and 16-filter convs (about 4 times faster an update than the
# preset's 48 px and 32 filters) and evaluations of 10 episodes every 20k frames (as many
# episodes as 5 every 10k, with a narrower random band), then its curves beside the committed
# reference runs of the same command and the random policy's band, and its returns beside
# the references.
DEMO_FRAMES ?= 80000
DEMO_SETTINGS ?= --set render_size=32 --set num_filters=16 --set pad=2 \
	--set eval_every_frames=20000 --set eval_episodes=10
demo: setup
	$(VENV)/bin/harness run --algo drq --task dmc/cartpole-swingup --preset cpu --seeds 2 \
		--frames $(DEMO_FRAMES) $(DEMO_SETTINGS) --executor local --threads 1 --out $(OUT)
	$(VENV)/bin/harness plot $(OUT) --figure 4 --reference results/reference/demo --out $(OUT)/figures
	$(VENV)/bin/harness validate $(OUT) --against results/reference/demo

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
