# Teaching by a person: corrections from a keyboard or gamepad while BD-COACH / D-COACH learns.
# Defaults follow the thesis' human-teacher experiments (section 5.2).
defaults:
  - env: kuka_push_box
  - method: bd_coach
  - teacher: keyboard
  - logger: csv
  - _self_

observation: relative        # Meta-World only: relative (6 values) | absolute (9 values)
error_magnitude: ${oc.select:env.error_magnitude,0.5}  # e: the task's thesis value (push-box 0.5, park-box 0.3), else 0.5
buffer_size: ${oc.select:env.buffer_size,10000}  # K (the thesis: 10000, never filled by one person)
batch_size: 20
buffer_sampling_rate: 10     # b
policy_lr: 1.0e-3
human_model_lr: 1.0e-3
policy_cells: [256, 128]
human_model_cells: [512, 512]
human_model_feedback: continuous  # BD-COACH's batch labels: H(s, a) as it is (Algorithm 4) | rounded to {-1, 0, 1}

seed: 0
total_steps: 100000000       # the session ends when you quit (or after this many steps)
eval_interval: 5             # training episodes between evaluations (the thesis: every 5)
eval_episodes: 1             # evaluation episodes, shown in the window, corrections ignored
num_threads: 1

speed: 1.0                   # wall-clock pacing: a step shows for dt / speed seconds
realtime: true               # false: as fast as possible (scripted sessions, tests)
feedback_delay_steps: 0      # attribute a press to the frame shown this many steps earlier
checkpoint_every_s: 30       # seconds between checkpoints (also on quit, Ctrl-C, SIGTERM)
resume: null                 # a session's run folder: continue it where it stopped
script: null                 # a JSON file of scripted input events (demos, tests)
max_wall_s: null             # end the session after this many seconds (scripted sessions)

view:
  render_size: [480, 640]    # KUKA frames (height, width); Meta-World renders 480 x 480
  scale: 1.0                 # the scene is shown at render_size x scale
  quality: auto              # full (MSAA, shadows) | fast (neither: ~5x cheaper in software) | auto: full with a GPU
  show_scene: true           # false: no render, a grey box (tests)
  screenshot: null           # a PNG path: the window is saved there when the session ends

env:
  env_kwargs:
    render_mode: rgb_array   # the window shows the MuJoCo offscreen render

hydra:
  run:
    dir: runs/teach/${env.name}/${method.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
