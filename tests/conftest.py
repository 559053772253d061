"""Shared pytest fixtures (keep minimal)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, fixed-seed generator per test."""
    return np.random.default_rng(20260213)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="module")
def ci(tmp_path_factory) -> Path:
    """``datasets/ci.toml`` generated once per test process (shared by the test modules)."""
    from simgen.dataset.generate import generate

    root = tmp_path_factory.getbasetemp() / "ci_dataset"
    if not (root / "manifest.json").is_file():
        generate(REPO / "datasets" / "ci.toml", root, progress=False, overwrite=root.exists())
    return root
