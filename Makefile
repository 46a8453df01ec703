# tdec: `make demo` runs the main job, `make test` the test suite; both set up from nothing first.
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
ENV := source ./env.sh

.PHONY: setup demo test stress bench lint clean

setup:
	@bash scripts/setup.sh

# The published B pick drives three robots for 5 test episodes (its own fleet: the stock agents loading it) while
# mappo_tdec learns B from scratch on the graph (madpg_tdec, the paper's learner, stays near standing still at
# this budget); the run ends with the trained team beside the pick, the controller, random actions and standing
# still on the same 50 test episodes.
demo: setup
	@echo "make demo: the published B pick drives the robots for 5 test episodes; mappo_tdec learns B from scratch for 400 episodes (the paper's madpg_tdec stays near standing still at this budget)"
	@$(ENV) && tdec graph --scenario navigation --agents 3 --algo mappo_tdec --set ppo_agent_id=false --episodes 400 \
	  --pick-episodes 5 --test-episodes 50 --out runs/demo

# One pytest worker per core, each test file whole on one worker (its module fixtures built once);
# every test that starts ROS holds a ROS domain of its own (conftest.py), so workers never share one.
# Then the `realtime` tests alone: a realtime world scores late commands, and a loaded CPU makes them late.
test: setup
	@$(ENV) && status=0 && { python -m pytest -n auto --dist loadfile -m "not realtime" || status=$$?; } \
	  && { python -m pytest -m realtime || status=$$?; } && exit $$status

# The suite from fresh clones beside a busy core (scripts/stress_suite.sh --help: RUNS, one file K times).
stress:
	@bash scripts/stress_suite.sh --runs $${RUNS:-3}

bench: setup
	@$(ENV) && tdec bench

lint: setup
	@$(ENV) && ruff check .

clean:
	rm -rf ros_ws/build ros_ws/install ros_ws/log
