"""Where the repository's data folders are: the one owner of these paths.

``cameras/`` holds camera profiles, ``scenes/`` scene recipes and ``datasets/`` dataset recipes
(generated datasets go under it, git-ignored).
"""

from __future__ import annotations

from pathlib import Path

REPO_DIR = Path(__file__).resolve().parent.parent
CAMERAS_DIR = REPO_DIR / "cameras"
SCENES_DIR = REPO_DIR / "scenes"
DATASETS_DIR = REPO_DIR / "datasets"
