"""oca_bench: regenerate the OCA paper's image-to-point-cloud registration experiments."""

from pathlib import Path

from omegaconf import OmegaConf

__version__ = "0.1.0"

REPO_ROOT = Path(__file__).resolve().parent.parent

if not OmegaConf.has_resolver("oca_root"):
    # `${oca_root:}` in configs: the repository root, so outputs default to <repo>/outputs
    # whatever the working directory.
    OmegaConf.register_new_resolver("oca_root", lambda: str(REPO_ROOT))
