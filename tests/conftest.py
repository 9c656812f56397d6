"""Shared fixtures and Hypothesis strategies."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import settings
from hypothesis import strategies as st

import deltacomp as dc

# CI: the same 60 examples on every run (derandomize), so that a landing does not depend on
# the draw; the random search for new failures is the job of "dev" and "stress".
settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
settings.register_profile("dev", max_examples=30, deadline=None)
# run by hand to shake out rare failures: HYPOTHESIS_PROFILE=stress python -m pytest -q
settings.register_profile("stress", max_examples=3000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def random_errors(rng: np.random.Generator, scale: float = 0.02) -> dc.ErrorParams:
    """Errors of Table 2's size (mm or rad) in random directions, dd included."""
    return dc.ErrorParams.from_vector(rng.uniform(-scale, scale, 25))


def random_robot(rng: np.random.Generator, scale: float = 0.02) -> dc.DeltaRobot:
    return dc.DeltaRobot.paper().with_errors(random_errors(rng, scale))


def any_robot(rng: np.random.Generator) -> dc.DeltaRobot:
    """Random geometry (not only the paper's), errors from zero to large."""
    scale = rng.choice([0.0, 0.02, 0.5])
    return dc.DeltaRobot(
        r1=rng.uniform(100, 300), r2=rng.uniform(30, 150), a=rng.uniform(150, 300),
        c=rng.uniform(350, 700), d=rng.uniform(0, 50),
        alpha=np.radians([0, 120, 240]) + rng.uniform(-0.1, 0.1, 3),
    ).with_errors(random_errors(rng, scale))


def random_workspace_points(rng: np.random.Generator, n: int) -> np.ndarray:
    """Points well inside the paper robot's workspace (a cylinder below the base)."""
    r = 100.0 * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    y = rng.uniform(-560.0, -400.0, n)
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=-1)


seeds = st.integers(min_value=0, max_value=2**32 - 1)


@pytest.fixture
def paper() -> dc.DeltaRobot:
    return dc.DeltaRobot.paper()


@pytest.fixture
def table2() -> dc.DeltaRobot:
    return dc.DeltaRobot.paper_table2()


@pytest.fixture
def trajectory() -> np.ndarray:
    return dc.paper_trajectory(dc.paper_times())


@pytest.fixture(params=dc.backends.registered_backends())
def each_backend(request):
    """Run the test once per registered backend, inside ``with dc.backend(name):``; a backend
    that cannot run here is reported as skipped (never silently compared with itself)."""
    name = request.param
    if name not in dc.available_backends():
        pytest.skip(f"backend {name!r} is not available here")
    with dc.backend(name):
        yield name


@pytest.fixture(autouse=True)
def _no_backend_selection_left_behind():
    """Every test leaves the backend selection of the test process as it found it: a command
    run outside ``cli.main``'s own context (which ``backends.select`` changes for the command
    only) once left the NumPy backend selected for every test after it."""
    from deltacomp import backends

    before = (backends._scoped.get(), backends._scoped_threads.get())
    yield
    after = (backends._scoped.get(), backends._scoped_threads.get())
    assert after == before, f"the test left the backend selection {after} (was {before})"
