# @package _global_
# Figure 5.3 (and Annex B, Figure B.3) of the thesis: each method at its best (e, K) from
# Figures 5.1 and 5.2, with relative against absolute observations, on the three Meta-World
# tasks; 12 jobs, each training num_seeds seeds in one process (torchrl_coach/trainers/vectorized.py).
#
#   python recipes/train.py -m +experiment=fig5_3
#   python recipes/plot.py multirun/chapter5 --select <its cells> --out figures/fig5_3  (docs/results.md)
#
# The best (e, K) per method: recipes/best_setting.py chooses it from the published cells of
# Figures 5.1 and 5.2 (the thesis' rule, section 4.1.1: one combination per method; scored
# by the mean success over all evaluations, averaged over seeds and tasks) and prints the
# best.<method>.* overrides to run with (docs/results.md "Figure 5.3"). D-COACH: e = 0.1,
# K = 30000 (one evaluation episode of 9000 ahead of K = 15000). BD-COACH: e = 1, K = 15000
# (0.986 over the three tasks; e = 0.1, K = 30000 next at 0.978).
# error_magnitude / buffer_size follow the job's method through the interpolations below;
# setting them on the command line overrides both.
best:
  bd_coach:
    error_magnitude: 1.0
    buffer_size: 15000
  d_coach:
    error_magnitude: 0.1
    buffer_size: 30000
error_magnitude: ${best.${method.name}.error_magnitude}
buffer_size: ${best.${method.name}.buffer_size}
total_steps: 75000
eval_interval: 2500
eval_episodes: 5             # each policy evaluated five times (chapter 5)
seed: 0
num_seeds: 20                # 20 trainings per curve (chapter 5): seeds 0..19
teacher:                     # the simulated teacher of section 4.1.5: P_h = 0.9 exp(-1.5e-5 t)
  kind: simulated
  alpha: 0.9
  tau: 1.5e-5
  epsilon: 0.1
  oracle_action: raw         # the oracle's command as it is (section 4.1.5); clipped: the ablation

grid:                        # a resumable grid (torchrl_coach/runs/grid.py): finished cells are skipped,
  figure: fig5_3              # a stopped one continues from its checkpoint, and each cell's
  results_dir: results/grid  # aggregate goes to <results_dir>/<figure>/<task>/<method>/<cell>.csv

logger:                      # with logger=wandb: one project for the thesis' figures, one group per cell
  project: torchrl_coach_thesis
  group: fig5_3/${env.name}/${method.name}/e${error_magnitude}_K${buffer_size}_${observation}
  tags: [fig5_3]

hydra:
  callbacks:
    publish_cell:            # writes a finished cell's aggregate (at the end of each job)
      _target_: torchrl_coach.runs.grid.PublishCell
  sweeper:
    params:                  # jobs run in this order: the first value of observation first
      observation: relative,absolute
      env: plate_slide,drawer_open,button_press_topdown
      method: bd_coach,d_coach
  sweep:                     # no timestamp: the three figures share their common cells
    dir: multirun/chapter5
    subdir: ${env.name}/${method.name}/e${error_magnitude}_K${buffer_size}_${observation}_${teacher.oracle_action}_seed${seed}_n${num_seeds}
