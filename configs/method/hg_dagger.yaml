# HG-DAgger (Kelly et al., 2019; torchrl_coach/trainers/hg_dagger.py): the simulated teacher intervenes
# where it would correct (teacher.alpha, tau, epsilon, noise), its action (the oracle's, clipped
# to the action bounds) is executed and stored with the state in the aggregated data set, and
# the policy is regressed on it (TorchRL's BCLoss) at each intervention and every
# buffer_sampling_rate steps, with the COACH methods' network, Adam (policy_lr) and batch_size.
# error_magnitude, buffer_size and the human model are not used. num_seeds=N trains N seeds in
# one process (torchrl_coach/trainers/vectorized_hg_dagger.py).
name: hg_dagger
