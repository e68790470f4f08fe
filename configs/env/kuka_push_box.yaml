# Simulated KUKA LBR iiwa 7 pushing a box to the green cross (thesis 4.2.1); see docs/kuka.md.
# Thesis, human teacher (5.2.1): error magnitude e = 0.5, buffer size K = 10000.
name: kuka-push-box
max_episode_steps: 400  # 20 s at the 20 Hz control rate
env_kwargs:
  disturbance: 0.0  # probability per episode of one random push on the box
