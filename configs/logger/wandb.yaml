# TorchRL's WandbLogger (the CSV files are written too); docs/tracking.md.
# Runs offline when no W&B credentials are set (WANDB_API_KEY or `wandb login`).
backend: wandb
project: torchrl_coach
entity: null                 # null: your default W&B entity (user or team)
group: null                  # null: the grid cell, <task>/<method>/e<e>_K<K>[_<observation>]
tags: []                     # e.g. logger.tags=[fig5_1,ablation]
offline: auto                # auto | true | false
