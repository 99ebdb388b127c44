#!/bin/bash
# The comparison of docs/guidance.md (run 2026-12-12 on the 2-core CPU machine, both cores busy with it):
# pure against guided MCTS at equal iterations and at equal wall-clock time per decision, the network
# alone (`learned`) and PIBT, with the shipped checkpoint (policies/data/guided-v1). 16 agents on all
# 100 maps of both suites; 4 and 8 agents on the first 30 maps (10 for equal time; CPU time). Needs the install of the README.
#   bash docs/guidance/compare.sh && python docs/guidance/tables.py results/guidance/*
set -e
ITER="pibt learned subgoal_mamcts_plus:iterations=100 subgoal_mamcts_plus:iterations=300 subgoal_mamcts_plus
      nn_prior_mamcts:iterations=100 nn_prior_mamcts:iterations=200 nn_prior_mamcts:iterations=300 nn_prior_mamcts
      guided_mamcts:iterations=100 guided_mamcts:iterations=200 guided_mamcts:iterations=300 guided_mamcts"
# the distance tail (SearchConfig.rollout_tail; tried in a second session), 16 agents only
TAIL="subgoal_mamcts_plus:rollout_tail=distance nn_prior_mamcts:iterations=100,rollout_tail=distance
      nn_prior_mamcts:iterations=200,rollout_tail=distance nn_prior_mamcts:iterations=300,rollout_tail=distance
      nn_prior_mamcts:rollout_tail=distance"
CLOCK="subgoal_mamcts_plus:iterations=5000,time_budget=0.05 nn_prior_mamcts:iterations=5000,time_budget=0.05
       guided_mamcts:iterations=5000,time_budget=0.05"
# the small-budget preset (third session; its own folders, 200 iterations)
DAGGER="dagger_mamcts"
run() { mapf-hybrid eval --suite $1 --agents $2 --maps $3 --workers 2 --no-progress --out results/guidance/$4 --algos $5; }
for suite in cooperative-16x16 labmaze-15x15; do run $suite "16" 100 $suite-16 "$ITER $TAIL"; done
for suite in cooperative-16x16 labmaze-15x15; do run $suite "16" 100 $suite-16-clock "$CLOCK"; done
for suite in cooperative-16x16 labmaze-15x15; do run $suite "4 8" 30 $suite-4-8 "$ITER"; done
for suite in cooperative-16x16 labmaze-15x15; do run $suite "4 8" 10 $suite-4-8-clock "$CLOCK"; done
for suite in cooperative-16x16 labmaze-15x15; do run $suite "16" 100 $suite-16-dagger "$DAGGER"; done
for suite in cooperative-16x16 labmaze-15x15; do run $suite "4 8" 30 $suite-4-8-dagger "$DAGGER"; done
