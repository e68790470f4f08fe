# @package _global_
# The robustness study (docs/robustness.md): mean success over all evaluations against the
# teacher's noise level, for BD-COACH, D-COACH and HG-DAgger on the three Meta-World tasks,
# relative observations, the thesis' simulated teacher with one noise model at a time
# (torchrl_coach/teachers/noise.py): a wrong sign per dimension with probability 0, 0.1, 0.2, 0.3,
# or the oracle's difference rotated by 30 or 60 degrees (0 degrees is the noiseless cell, shared).
#
#   python recipes/train.py -m +experiment=robustness             # BD-COACH, D-COACH: 36 jobs of 5 seeds
#   python recipes/train.py -m +experiment=robustness method=hg_dagger    # 18 jobs of 5 seeds
#   python recipes/robustness.py results/grid/robustness --out results/robustness
#
# Each job trains its 5 seeds in one process (torchrl_coach/trainers/vectorized.py,
# vectorized_hg_dagger.py); `num_seeds=1 seed=0,1,2,3,4` runs HG-DAgger one seed per job
# instead (the cells of the short study were run so). All write to the same grid: a finished
# cell is skipped when a command runs again, a stopped one continues from its checkpoint,
# and each finished cell's tables go to results/grid/robustness/<task>/<method>/
# (torchrl_coach/runs/grid.py).
# A command-line value of a swept key replaces its sweep, e.g. `env=plate_slide` runs one task,
# `teacher.noise={sign_flip:0.1}` one noise level.
#
# Each method at its best (e, K) of Figures 5.1 / 5.2, as in configs/experiment/fig5_3.yaml
# (recipes/best_setting.py): D-COACH e = 0.1, K = 30000; BD-COACH e = 1, K = 15000 (two cells
# run at e = 0.1 before this choice are kept in results/robustness_t75000_bd_e0.1: a grid
# refuses a cell whose published files were made at another setting, naming it). A training
# shorter than K corrections never fills its buffer, so there K changes nothing
# (tests/test_vectorized.py). HG-DAgger reads neither
# (its data set keeps every intervention).
best:
  bd_coach:
    error_magnitude: 1.0
    buffer_size: 15000
  d_coach:
    error_magnitude: 0.1
    buffer_size: 30000
  coach:                     # basic COACH (Algorithm 2) at the e of the other two; it has no buffer
    error_magnitude: 0.1
    buffer_size: 15000       # not used
  hg_dagger:
    error_magnitude: 0.1     # not used
    buffer_size: 15000       # not used
error_magnitude: ${best.${method.name}.error_magnitude}
buffer_size: ${best.${method.name}.buffer_size}
observation: relative
total_steps: 75000
eval_interval: 2500
eval_episodes: 5
seed: 0
num_seeds: 5                 # 5 seeds per cell
teacher:                     # the simulated teacher of section 4.1.5, plus one noise model
  kind: simulated
  alpha: 0.9
  tau: 1.5e-5
  epsilon: 0.1
  oracle_action: raw

grid:
  figure: robustness
  results_dir: results/grid

logger:
  project: torchrl_coach_robustness
  group: robustness/${env.name}/${method.name}/sf${teacher.noise.sign_flip}_dir${teacher.noise.direction_deg}
  tags: [robustness]

hydra:
  callbacks:
    publish_cell:
      _target_: torchrl_coach.runs.grid.PublishCell
  sweeper:
    params:                  # a dict value merges into teacher.noise: the other models stay at 0
      teacher.noise: "{sign_flip:0.0},{sign_flip:0.1},{sign_flip:0.2},{sign_flip:0.3},{direction_deg:30.0},{direction_deg:60.0}"
      env: plate_slide,drawer_open,button_press_topdown
      method: bd_coach,d_coach
  sweep:
    dir: multirun/robustness
    subdir: ${env.name}/${method.name}/sf${teacher.noise.sign_flip}_dir${teacher.noise.direction_deg}_miss${teacher.noise.missed}_d${teacher.noise.delay_steps}_std${teacher.noise.action_std}_seed${seed}_n${num_seeds}
