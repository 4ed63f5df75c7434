"""Fixtures shared across the test folders."""
import os

import pytest

# keep tests from fighting over the two cores, and make timings reproducible: under pytest-xdist each of
# the two workers takes one core
os.environ.setdefault("OMP_NUM_THREADS", "1" if "PYTEST_XDIST_WORKER" in os.environ else "2")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A 32 px synthetic dataset of the built-in head: 12 train and 4 test frames."""
    from imavatar.data.synth import SynthConfig, generate
    from imavatar.morphable.subject import resolve_subject

    out = tmp_path_factory.mktemp("tiny_data")
    generate(out, resolve_subject("builtin:0"), SynthConfig(resolution=32, train_frames=12, test_frames=4),
             overwrite=True, progress=False)
    return out


@pytest.fixture(scope="session", autouse=True)
def small_identity_space(tmp_path_factory):
    """The built-in identity space made of 8 subjects (7 components) in a cache of this session's own.

    The real space registers 200 subjects (minutes, cached under the user's cache folder); the
    tests check its mechanics, which do not depend on how many people it is made of.
    """
    from imavatar.morphable.builtin import cache, shape_space

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(cache.ENV_VAR, str(tmp_path_factory.mktemp("imavatar_cache")))
        mp.setattr(shape_space, "BUILD_SUBJECTS", range(1, 9))
        mp.setattr(shape_space, "N_COMPONENTS", 7)
        yield shape_space.builtin_shape_space
