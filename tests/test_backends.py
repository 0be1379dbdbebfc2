"""The local backend's worker processes."""

import os

from pokeplan.backends import backend, one_blas_thread_per_worker


def test_local_workers_get_one_blas_thread_each_and_a_users_setting_is_kept(monkeypatch):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    jobs = ["OPENBLAS_NUM_THREADS"] * 2
    assert list(backend("local").map_unordered(os.getenv, jobs, workers=2)) == ["1", "1"]
    assert "OPENBLAS_NUM_THREADS" not in os.environ  # this process is left as it was
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "3")
    assert list(backend("local").map_unordered(os.getenv, jobs, workers=2)) == ["3", "3"]
    with one_blas_thread_per_worker():
        assert os.environ["OPENBLAS_NUM_THREADS"] == "3"
    assert os.environ["OPENBLAS_NUM_THREADS"] == "3"
