# Meta-World button-press-topdown (runs as button-press-topdown-v3, see docs)
name: button-press-topdown
max_episode_steps: 500
