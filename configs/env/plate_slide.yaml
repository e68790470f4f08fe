# Meta-World plate-slide (runs as plate-slide-v3, see docs)
name: plate-slide
max_episode_steps: 500
