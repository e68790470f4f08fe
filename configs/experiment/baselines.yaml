# @package _global_
# The thesis' other two algorithms beside BD-COACH and D-COACH (docs/results.md, "Baselines with
# the thesis' teacher"):
# basic COACH (Algorithm 2) at Figure 5.1's settings with e = 0.1 (relative observations,
# 75000 steps, the thesis' teacher), 10 seeds per task, as a resumable grid whose cells go to
# results/grid/baselines/<task>/<method>/:
#
#   python recipes/train.py -m +experiment=baselines
#   python recipes/train.py -m +experiment=baselines method=dagger num_seeds=1 seed=0,1,2,3,4,5,6,7,8,9
#
# DAgger (Algorithm 1) trains one seed per process: each seed is its own cell, and
# recipes/compare.py --grid joins the cells of one task into one group of seeds. Its e and K
# are not used (the cell names keep them, as Figure 5.1's do).
#   python recipes/compare.py --grid results/grid/baselines \
#     results/grid/fig5_1/*/*/e0.1_K15000_relative_raw_seed0_n20_seeds.csv --out results/grid/baselines/figure
defaults:
  - fig5_1
  - _self_

error_magnitude: 0.1
num_seeds: 10

grid:
  figure: baselines

logger:
  group: baselines/${env.name}/${method.name}
  tags: [baselines]

hydra:
  sweeper:
    params:
      error_magnitude: 0.1
      method: coach
  sweep:
    dir: multirun/baselines
