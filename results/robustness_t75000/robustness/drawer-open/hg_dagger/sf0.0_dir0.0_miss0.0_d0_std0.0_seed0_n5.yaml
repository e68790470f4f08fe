env:
  name: drawer-open
  max_episode_steps: 500
method:
  name: hg_dagger
logger:
  backend: csv
  project: torchrl_coach_robustness
  group: robustness/drawer-open/hg_dagger/sf0.0_dir0.0
  tags:
  - robustness
observation: relative
error_magnitude: 0.1
buffer_size: 15000
batch_size: 20
buffer_sampling_rate: 10
policy_lr: 0.001
human_model_lr: 0.001
policy_cells:
- 256
- 128
human_model_cells:
- 512
- 512
human_model_feedback: continuous
teacher:
  kind: simulated
  alpha: 0.9
  tau: 1.5e-05
  epsilon: 0.1
  oracle_action: raw
  noise:
    sign_flip: 0.0
    direction_deg: 0.0
    missed: 0.0
    delay_steps: 0
    action_std: 0.0
seed: 0
num_seeds: 5
batched_env: serial
total_steps: 75000
eval_interval: 2500
eval_episodes: 5
num_threads: 1
overlap: false
progress: false
checkpoint: true
resume: null
video:
  every_n_evals: 0
  fps: 40
  downsample: 2
best:
  bd_coach:
    error_magnitude: 1.0
    buffer_size: 15000
  d_coach:
    error_magnitude: 0.1
    buffer_size: 30000
  coach:
    error_magnitude: 0.1
    buffer_size: 15000
  hg_dagger:
    error_magnitude: 0.1
    buffer_size: 15000
grid:
  figure: robustness
