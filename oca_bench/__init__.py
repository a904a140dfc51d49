"""oca_bench: regenerate the OCA paper's image-to-point-cloud registration experiments."""

from importlib.resources import files
from pathlib import Path

from omegaconf import OmegaConf

__version__ = "0.1.0"

# The package's own data, shipped in the wheel: the Hydra configs and the paper's tables.
PACKAGE_DIR = Path(str(files("oca_bench")))
CONF_DIR = PACKAGE_DIR / "conf"
PAPER_DIR = PACKAGE_DIR / "experiments"

# A source checkout (editable install) holds pyproject.toml beside the package; an installed
# wheel does not, and then outputs go under the working directory.
REPO_ROOT = PACKAGE_DIR.parent
IN_CHECKOUT = (REPO_ROOT / "pyproject.toml").is_file() and (REPO_ROOT / "oca_bench").is_dir()


def default_root() -> Path:
    """Where `outputs/` goes by default: the checkout's root, else the working directory."""
    return REPO_ROOT if IN_CHECKOUT else Path.cwd()


if not OmegaConf.has_resolver("oca_root"):
    # `${oca_root:}` in configs: the checkout's root (outputs default to <repo>/outputs whatever
    # the working directory), or the working directory for an installed wheel.
    OmegaConf.register_new_resolver("oca_root", lambda: str(default_root()))
