# @package _global_
# Figure 5.1 (and Annex B, Figure B.1) of the thesis: the error magnitude e in {0.01, 0.1, 1}
# at a fixed buffer size K, relative observations, BD-COACH and D-COACH on the three Meta-World
# tasks; 18 jobs, each training num_seeds seeds in one process (torchrl_coach/trainers/vectorized.py).
#
#   python recipes/train.py -m +experiment=fig5_1
#   python recipes/train.py -m +experiment=fig5_1 hydra/launcher=joblib hydra.launcher.n_jobs=4
#   python recipes/plot.py multirun/chapter5 --select <its cells> --out figures/fig5_1  (docs/results.md)
#
# Fixed K = 15000. The thesis states the three K values (3000, 15000, 30000) but not which one
# Figure 5.1 holds fixed (that sits in the figure, not in its text); 15000 is the middle one,
# 50% of the corrections a simulated teacher gives in a training (section 4.1.1).
# A command-line value of a swept key replaces its sweep, e.g. `env=plate_slide` runs one task.
observation: relative
buffer_size: 15000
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
  figure: fig5_1              # a stopped one continues from its checkpoint, and each cell's
  results_dir: results/grid  # aggregate goes to <results_dir>/<figure>/<task>/<method>/<cell>.csv

logger:                      # with logger=wandb: one project for the thesis' figures, one group per cell
  project: torchrl_coach_thesis
  group: fig5_1/${env.name}/${method.name}/e${error_magnitude}_K${buffer_size}_${observation}
  tags: [fig5_1]

hydra:
  callbacks:
    publish_cell:            # writes a finished cell's aggregate (at the end of each job)
      _target_: torchrl_coach.runs.grid.PublishCell
  sweeper:
    params:                  # jobs run in this order: the first value of error_magnitude first
      error_magnitude: 0.1,0.01,1.0
      env: plate_slide,drawer_open,button_press_topdown
      method: bd_coach,d_coach
  sweep:                     # no timestamp: the three figures share their common cells
    dir: multirun/chapter5
    subdir: ${env.name}/${method.name}/e${error_magnitude}_K${buffer_size}_${observation}_${teacher.oracle_action}_seed${seed}_n${num_seeds}
