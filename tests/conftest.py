import os
import warnings

# Headless rendering and input for every test (MuJoCo through OSMesa, pygame dummy drivers).
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")
# numpy's and scipy's OpenBLAS start a thread pool when first imported unless told one thread:
# tests/forked.py then cannot tell it from a library thread that makes forking unsafe
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
warnings.filterwarnings("ignore", category=UserWarning, module="torchrl")

import torch  # noqa: E402

torch.set_num_threads(1)
