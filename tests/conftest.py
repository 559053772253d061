"""Shared pytest fixtures (keep minimal)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, fixed-seed generator per test."""
    return np.random.default_rng(20260213)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def shared_data():
    """``shared_data(name)`` -> ``<repo>/../shared/data/<name>`` (a folder or file of the shared
    data sets, e.g. ``"real/flare7k_test"``); skips the calling test when it is absent."""

    def get(name: str) -> Path:
        path = SHARED_DATA / name
        if not path.exists():
            pytest.skip(f"shared data {name!r} not present ({path})")
        return path

    return get


@pytest.fixture(scope="module")
def ci(tmp_path_factory) -> Path:
    """``datasets/ci.toml`` generated once per test process (shared by the test modules)."""
    from simgen.dataset.generate import generate

    root = tmp_path_factory.getbasetemp() / "ci_dataset"
    if not (root / "manifest.json").is_file():
        generate(REPO / "datasets" / "ci.toml", root, progress=False, overwrite=root.exists())
    return root
