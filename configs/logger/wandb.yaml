# TorchRL's WandbLogger (the CSV files are written too).
# Runs offline when no W&B credentials are set (WANDB_API_KEY or `wandb login`).
backend: wandb
project: torchrl_coach
offline: auto                # auto | true | false
