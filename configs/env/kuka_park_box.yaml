# Simulated KUKA LBR iiwa 7 parking a box between two walls (thesis 4.2.2); see docs/kuka.md.
# Thesis, human teacher (5.2.2): error magnitude e = 0.3, buffer size K = 10000.
name: kuka-park-box
max_episode_steps: 720  # 36 s at the 20 Hz control rate
env_kwargs:
  disturbance: 0.0  # probability per episode of one random push on the box
