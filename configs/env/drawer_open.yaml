# Meta-World drawer-open (runs as drawer-open-v3, see docs)
name: drawer-open
max_episode_steps: 500
