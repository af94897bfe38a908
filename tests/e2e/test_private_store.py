"""The tests' own Minari store: a test run never writes to the user's."""


def test_tests_use_a_private_store_even_when_the_user_has_one(tmp_path):
    """A test that collects a dataset, run with the user's MINARI_DATASETS_PATH set, writes nothing there."""
    import os
    import subprocess
    import sys

    from conftest import REPO

    user_store = tmp_path / "user-store"
    env = dict(os.environ, MINARI_DATASETS_PATH=str(user_store), OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "tests/unit/test_learner.py::test_alpha_stage_lowers_alpha_where_data_is_suboptimal"],
                         cwd=REPO, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert not user_store.exists()
