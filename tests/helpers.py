"""Small helpers shared by the tests (imported as ``helpers``: pytest puts tests/ on sys.path)."""

from __future__ import annotations

import time

from pokeplan.dataset import Dataset
from pokeplan.errors import DatasetError


def wait_for_samples(path, n, timeout=60.0) -> int:
    """Poll a dataset that another process is writing until it holds ``n`` samples (or time runs out)."""
    deadline, count = time.time() + timeout, 0
    while time.time() < deadline and count < n:
        time.sleep(0.1)
        if path.exists():
            try:
                with Dataset.open(path) as ds:
                    count = len(ds)
            except DatasetError:
                count = 0  # the schema is being created
    return count


def one_line_error(res, code=2) -> str:
    """Assert a CliRunner result failed with ``code`` and exactly one ``pokeplan: error:`` line; return it."""
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("pokeplan: error:"), res.output
    return lines[0]
