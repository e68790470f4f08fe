# One D-COACH / BD-COACH training run with the thesis' simulated teacher.
# Defaults follow Table 4.1 and section 4.1.1 of the thesis.
defaults:
  - env: plate_slide
  - method: bd_coach
  - logger: csv
  - _self_
  - teacher: null              # teacher=person: configs/teacher/person.yaml over teacher below

observation: relative        # relative (6 values) | absolute (9 values); Meta-World only
error_magnitude: ${oc.select:env.error_magnitude,0.1}  # e (the task's thesis value, else 0.1): scalar, or one per action dimension
buffer_size: ${oc.select:env.buffer_size,15000}  # K, corrections kept (first in, first out): the task's thesis value, else 15000
batch_size: 20               # buffer sampling size
buffer_sampling_rate: 10     # b: a batch update every b steps
policy_lr: 1.0e-3
human_model_lr: 1.0e-3
policy_cells: [256, 128]
human_model_cells: [512, 512]
human_model_feedback: continuous  # BD-COACH's batch labels: H(s, a) as it is (Algorithm 4) | rounded to {-1, 0, 1}

teacher:
  kind: simulated
  alpha: 0.9                 # P_h = alpha * exp(-tau * t)
  tau: 1.5e-5
  epsilon: 0.1               # no correction on a dimension within epsilon of the oracle
  oracle_action: raw         # raw (the thesis: h = sign(a_oracle - a), the oracle as it is) | clipped | normalized
  noise:                     # a teacher that makes mistakes (torchrl_coach/teachers/noise.py); 0: off
    sign_flip: 0.0           # p: each dimension's sign wrong with probability p
    direction_deg: 0.0       # theta: a* - a rotated by theta degrees (random direction) before the sign
    missed: 0.0              # p: a step's feedback dropped with probability p
    delay_steps: 0           # d: the feedback for the step shown d steps earlier
    action_std: 0.0          # sigma: Gaussian noise on the oracle's action (DAgger's expert, HG-DAgger)

seed: 0
num_seeds: 1                 # > 1: that many runs (seeds seed .. seed+num_seeds-1) in one process
batched_env: vector          # num_seeds > 1: vector (Meta-World: one batched env) | serial | parallel (TorchRL SerialEnv / ParallelEnv)
total_steps: 75000           # 75000 steps of 0.0125 s: about 15 min of simulated time
eval_interval: 2500          # steps between evaluations
eval_episodes: 5             # the thesis evaluates each policy five times
num_threads: 1               # torch threads; small batches run fastest on one
overlap: auto                # auto: true where this process may use 2+ cores, the run has 5000+ steps and allows it | true: the env steps in a 2nd process while this one updates | false
envs_in_process: 0           # num_seeds > 1 with overlap: this many of the envs (the last seeds') step in this process after the updates, the others in the worker (the same steps); for machines with cores to spare
update_threads: 1            # num_seeds > 1: the batch updates in this many threads, each on its share of the seeds (the same bits); for machines with cores to spare (on 2 cores the env worker needs the second)
eval_worker: auto            # auto: true where this process may use 2+ cores and the run has 5000+ steps | true: the evaluations in a child process, beside the training | false
collector: lean              # single runs: lean (the env stepped by the loop itself) | torchrl (TorchRL's Collector); the same steps
progress: true               # tqdm progress bar
checkpoint: true             # save the run state at every evaluation
resume: null                 # a run folder to continue from its last checkpoint

video:                       # evaluation videos (single runs): <run>/logs/videos/video_<step>.mp4
  every_n_evals: 0           # record one extra greedy episode every N evaluations; 0: off
  fps: 40                    # Meta-World steps are 0.0125 s: 40 fps plays at half speed
  downsample: 2              # keep every n-th pixel row and column (480 x 480 -> 240 x 240)

hydra:
  run:
    dir: runs/${env.name}/${method.name}/${now:%Y-%m-%d_%H-%M-%S}_seed${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${env.name}_${method.name}_seed${seed}
  job:
    chdir: false
