# Simulated KUKA LBR iiwa 7 pushing a box to the green cross (thesis 4.2.1); see docs/kuka.md.
# The thesis' settings with its person (5.2.1) are the defaults: e = 0.5, K = 10000.
name: kuka-push-box
max_episode_steps: 400  # 20 s at the 20 Hz control rate
error_magnitude: 0.5  # e, the run's default (error_magnitude= overrides it)
buffer_size: 10000  # K, the run's default (buffer_size= overrides it)
strategy: reactive  # scripted teacher: reactive (pusher-slider controller) | smooth (a person's few long moves)
env_kwargs:
  observation_norm: true  # observation in the task's units (docs/kuka.md); false: the thesis' metres
  disturbance: 0.0  # probability per episode of one random push on the box
