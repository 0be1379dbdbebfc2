"""Small helpers shared by the tests (imported as ``helpers``: pytest puts tests/ on sys.path)."""

from __future__ import annotations

import time

import numpy as np

from pokeplan import se2
from pokeplan.dataset import Dataset
from pokeplan.errors import DatasetError
from pokeplan.objects import ObjectSpec
from pokeplan.worlds import ObjectLost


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


class ScriptedRobot:
    """A fake robot whose object moves exactly as the model predicts (the executor is under test)."""

    def __init__(self, model, start, lose_at=None):
        self.model = model
        self.spec = ObjectSpec.from_dict(model.object_spec)
        self.pose = np.asarray(start, float)
        self.pushes = []
        self.lose_at = lose_at

    def observe(self):
        return self.pose.copy()

    def execute(self, push):
        self.pushes.append(push)
        if self.lose_at is not None and len(self.pushes) > self.lose_at:
            raise ObjectLost("the object fell off")
        self.pose = se2.compose(self.pose, self.model.predict(self.spec.features(push.control[None]))[0])


class ShovedRobot(ScriptedRobot):
    """The object moves as the model predicts, but after the first push it is shoved 3 cm sideways (+y)."""

    def execute(self, push):
        super().execute(push)
        if len(self.pushes) == 1:
            self.pose = self.pose + np.array([0.0, 0.03, 0.0])
