# @package _global_
# DAgger (Algorithm 1 of the thesis, general version): T steps per iteration with
# pi_i = beta_i pi* + (1 - beta_i) pi_hat_i (a per-step choice), the task's oracle labelling
# every visited state, the labels aggregated into D, pi_hat_{i+1} regressed on D with the
# policy network, Adam (policy_lr) and batch_size of the COACH methods; the best pi_hat_i on
# validation is returned (models.pt). Needs num_seeds=1, overlap=false or auto, no resume.
# The teacher.* settings (alpha, tau, epsilon) are not used: the expert labels every state.
method:
  name: dagger

dagger:
  iterations: null           # N; null: total_steps / steps_per_iteration (75000 / 5000 = 15)
  steps_per_iteration: 5000  # T, env steps sampled with pi_i per iteration
  beta: 0.5                  # p
  beta_schedule: decay       # decay: beta_i = p^(i-1); constant: beta_i = p for i >= 2 (p = 0: simple DAgger); beta_1 = 1 always
  epochs: 1                  # passes over the aggregated D per iteration (mini-batches of batch_size)
  validation_episodes: 5     # greedy episodes per pi_hat_{i+1} in the validation env
