"""Score-guided diffusion (DmC stage 2): EDM, a residual-MLP denoiser, classifier-free guidance, Heun."""

from dmc.diffusion.edm import Churn, EDMConfig, guided, heun_sample
from dmc.diffusion.generate import (
    DiffusionModel, condition_values, fit, generate, sample_normalized, train_and_generate,
)
from dmc.diffusion.io import read_scores, write_synthetic
from dmc.diffusion.normalize import Layout, Normalizer, pack, unpack
from dmc.diffusion.profiles import PROFILES, Profile, get_profile
from dmc.diffusion.train import train

__all__ = [
    "PROFILES", "Churn", "DiffusionModel", "EDMConfig", "Layout", "Normalizer", "Profile", "condition_values",
    "fit", "generate", "get_profile", "guided", "heun_sample", "pack", "read_scores", "sample_normalized",
    "train", "train_and_generate", "unpack", "write_synthetic",
]
